"""`relay-sim experiment`: the paper's results (Sec. 5) reproduced, then taken further.

Modules, one concept each:

    registry.py   the experiments by name; running a selection, RESULTS.md
    runner.py     settings, seeds (run i uses S + i), the process pool, the run cache
    missions.py   one fast-time dynamic mission per spec, with fault injection
    static.py     S1 (Fig. 9) and S2 (Fig. 10): PSO placement per metric
    dynamic.py    D1-D5 (Figs. 12-17): horizon, baselines, UAV count, dynamics, relays
    timing.py     T1 (Table 4, Fig. 18) and beyond-scale: time per NMPC iteration
    beyond.py     beyond-search (exhaustive, longer horizons) and beyond-robustness
    airspace.py   beyond-airspace: the cost of safety (separation, keep-in, no-fly)
    common.py     sizes, verdicts and CSVs the dynamic experiments share
    stats.py      mean, std, 95 % t intervals, paired differences, power
    report.py     CSV and markdown writers, claims, claim.md and RESULTS.md
    plotting.py   figures in the paper's form
"""

from sitl_sim.harness.experiments.registry import ALL, EXPERIMENTS, Experiment, run_experiments
from sitl_sim.harness.experiments.runner import Context, Settings

__all__ = ["ALL", "EXPERIMENTS", "Experiment", "run_experiments", "Context", "Settings"]
