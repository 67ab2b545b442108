"""`relay-sim evaluate [SCENARIO] [--json]`: the network of a scenario's start positions.

Loads the scenario and its city, computes W_t for every link (Eqs. 3-8, with exact
in-building lengths), the minimum spanning tree and the metrics J_GMC, J_WCC, beta
and J_mGMC (Eqs. 9-16, beta at the scenario's W_d), once for all nodes and once for
the ground nodes alone (what the city gives without relays).

Nodes are in matrix order: the UAVs first, then the ground vehicles, each in file
order. With --json, stdout is ONE object:

    nodes        ids in matrix order (UAV ids as integers, ground ids as strings)
    weights      n x n W_t, row i transmits to column j, zero diagonal
    tree_edges   [[i, j], ...] with i < j, indices into nodes
    gmc, wcc, mgmc, beta
    ground_only  {nodes, tree_edges, gmc, wcc, mgmc, beta} of the ground nodes alone;
                 its tree_edges index its own nodes

A malformed scenario prints one error line naming the field and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from protocol.links.cli import add_subcommand
from sitl_sim.scenarios import add_scenario_argument

if TYPE_CHECKING:
    from companion.comms.network import NetworkEval, Obstructing
    from protocol.scenario import Scenario

__all__ = ["add_parser", "run", "ScenarioEvaluation", "evaluate_scenario"]

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "evaluate",
                       "link weights, spanning tree and metrics of a scenario's start positions",
                       __doc__)
    add_scenario_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


@dataclass(frozen=True, eq=False)
class ScenarioEvaluation:
    """A scenario's network with all nodes and with the ground nodes alone."""

    node_ids: tuple[int | str, ...]  # matrix order: UAVs, then ground vehicles
    network: NetworkEval
    ground_ids: tuple[str, ...]
    ground_only: NetworkEval

    def to_json(self) -> dict[str, Any]:
        return {
            "nodes": list(self.node_ids),
            "weights": self.network.weights.tolist(),
            "inside_m": self.network.inside_m.tolist(),
            "tree_edges": self.network.tree_edges.tolist(),
            "gmc": self.network.gmc,
            "wcc": self.network.wcc,
            "mgmc": self.network.mgmc,
            "beta": self.network.beta,
            "ground_only": {
                "nodes": list(self.ground_ids),
                "tree_edges": self.ground_only.tree_edges.tolist(),
                "gmc": self.ground_only.gmc,
                "wcc": self.ground_only.wcc,
                "mgmc": self.ground_only.mgmc,
                "beta": self.ground_only.beta,
            },
        }


def evaluate_scenario(
    scenario: Scenario, obstruction: Obstructing | None = None
) -> ScenarioEvaluation:
    """Both networks of ``scenario``; ``obstruction`` None builds one from its city."""
    import numpy as np

    from companion.comms.network import evaluate_network

    if obstruction is None:
        from protocol.buildings import load_city

        city = load_city(scenario)  # a malformed building file fails here, as ScenarioError

        from companion.comms.obstruction import Obstruction

        obstruction = Obstruction(city)
    uav_pos = [u.position_m for u in scenario.uavs]
    ground_pos = [g.position_m for g in scenario.ground]
    pos = np.array(uav_pos + ground_pos, dtype=np.float64).reshape(-1, 3)
    is_uav = np.arange(len(pos)) < len(uav_pos)
    w_d = scenario.desired_weight
    full = evaluate_network(pos, is_uav, scenario.radio, obstruction, w_d)
    ground = evaluate_network(pos[len(uav_pos):], is_uav[len(uav_pos):], scenario.radio,
                              obstruction, w_d)
    return ScenarioEvaluation(
        node_ids=tuple([u.id for u in scenario.uavs] + [g.id for g in scenario.ground]),
        network=full,
        ground_ids=tuple(g.id for g in scenario.ground),
        ground_only=ground,
    )


def _label(node_id: int | str) -> str:
    return f"uav {node_id}" if isinstance(node_id, int) else str(node_id)


def _network_lines(title: str, ids: tuple, net: NetworkEval, w_d: float) -> list[str]:
    labels = [_label(i) for i in ids]
    width = max([9] + [len(s) + 1 for s in labels])
    lines = [f"{title}: {len(ids)} nodes"]
    if not ids:
        return lines + ["  (no nodes)"]
    lines.append("  link weights W_t (row transmits to column):")
    lines.append(" " * (width + 2) + "".join(f"{s:>{width}}" for s in labels))
    for label, row in zip(labels, net.weights, strict=True):
        lines.append(f"  {label:<{width}}" + "".join(f"{x:>{width}.4g}" for x in row))
    lines.append(f"  minimum spanning tree ({len(net.tree_edges)} edges):")
    for (i, j), w in zip(net.tree_edges, net.tree_weights, strict=True):
        weak = "  weak" if w > w_d else ""
        lines.append(f"    {labels[i]:>{width}} -- {labels[j]:<{width}} W_t = {w:10.4g}"
                     f"   in buildings {net.inside_m[i, j]:8.2f} m{weak}")
    lines.append(f"  J_GMC = {net.gmc:.6g}   J_WCC = {net.wcc:.6g}   beta = {net.beta}   "
                 f"J_mGMC = {net.mgmc:.6g}")
    return lines


def format_evaluation(scenario: Scenario, ev: ScenarioEvaluation) -> str:
    """The human-readable report."""
    head = [
        f"scenario {scenario.name or '(unnamed)'} ({scenario.source})",
        f"  W_d = {scenario.desired_weight:.6g} (P_d = {scenario.desired_probability:.4g}), "
        f"range policy {scenario.radio.range_policy}",
    ]
    w_d = scenario.desired_weight
    body = _network_lines("with UAVs", ev.node_ids, ev.network, w_d)
    ground = _network_lines("ground nodes alone", ev.ground_ids, ev.ground_only, w_d)
    return "\n".join(head + [""] + body + [""] + ground)


def run(args: argparse.Namespace) -> int:
    from protocol.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    ev = evaluate_scenario(scenario)
    if args.json:
        print(json.dumps(ev.to_json()))
    else:
        print(format_evaluation(scenario, ev))
    return 0
