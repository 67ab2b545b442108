"""Everything that stands in for the world: the fixed-wing autopilot stand-in, ground
traffic, city and scenario generation, and the harness that runs and evaluates missions.

`sitl_sim.autopilot` and `sitl_sim.ground` never import `companion`; only
`sitl_sim.harness` imports both sides.
"""
