"""`relay-sim evaluate` over the real Delft district agrees with a dense-sampling check.

The oracle samples every link every 5 cm and counts the samples that fall inside a
building footprint (shapely point-in-polygon) and between the building's base and top;
it shares nothing with the analytic kernel but the building geometry.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import shapely

from protocol.buildings import load_city
from protocol.scenario import load_scenario
from sitl_sim.scenarios import DELFT_SCENARIO

RELAY_SIM = str(Path(sys.executable).with_name("relay-sim"))
STEP_M = 0.05


def sampled_inside_m(prisms, a, b) -> float:
    length = float(np.linalg.norm(b - a))
    if length == 0.0:
        return 0.0
    n = max(2, int(np.ceil(length / STEP_M)))
    t = (np.arange(n) + 0.5) / n  # midpoints of n equal pieces
    pts = a + t[:, None] * (b - a)
    inside = np.zeros(n, dtype=bool)
    for footprint, zmin, zmax in prisms:
        in_z = (pts[:, 2] >= zmin) & (pts[:, 2] <= zmax)
        if not in_z.any():
            continue
        inside |= in_z & shapely.contains_xy(footprint, pts[:, 0], pts[:, 1])
    return inside.sum() / n * length


def test_delft_evaluate_matches_dense_sampling():
    out = subprocess.run([RELAY_SIM, "evaluate", str(DELFT_SCENARIO), "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(out.stdout)
    scenario = load_scenario(DELFT_SCENARIO)
    city = load_city(scenario)
    assert city.n_buildings == 160 and len(city.prisms) == 160
    prisms = [(p.footprint(), p.zmin_m, p.zmax_m) for p in city.prisms]
    for fp, _, _ in prisms:
        shapely.prepare(fp)

    pos = np.array([u.position_m for u in scenario.uavs] + [g.position_m for g in scenario.ground])
    inside = np.array(result["inside_m"])
    weights = np.array(result["weights"])
    n = len(pos)
    assert inside.shape == (n, n) and len(result["nodes"]) == n
    errors = []
    blocked = 0
    for i in range(n):
        for j in range(i + 1, n):
            oracle = sampled_inside_m(prisms, pos[i], pos[j])
            errors.append(abs(inside[i, j] - oracle))
            blocked += oracle > 1.0
            # Eq. 8 with the defaults: W_t = W_o + W_pb * l_b, W_pb = 1 per metre.
            d = np.linalg.norm(pos[i] - pos[j])
            w_o = 1e-9 * 1.0 * d**3 / (1.0 * 0.01)
            assert weights[i, j] == np.float64(weights[j, i])
            assert abs(weights[i, j] - (w_o + inside[i, j])) < 1e-9 * max(1.0, weights[i, j])
    assert max(errors) <= 0.5, max(errors)
    assert blocked >= 10  # the check is not vacuous: many Delft links cross buildings
