"""`relay-sim bench`: the benchmarks, one module per suite (`cmd` is the subcommand).

    comms     geometry (obstruction lengths), network (tree + metrics)
    planner   one UAV's whole NMPC iteration; faithful_ga, the paper-faithful GA timing
    pruning   the fixed-fixed link pruning against its threshold
    input     the fix path through the core
    fast      whole-process `relay-sim fast`, optionally against another checkout
"""
