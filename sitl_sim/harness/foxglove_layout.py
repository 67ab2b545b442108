"""The Foxglove layout that opens a mission scene ready to watch (docs/foxglove/relay-mission.json).

`mission_layout` is the layout in the app's own export format (what Layouts > Export
writes and Layouts > Import from file reads): ``configById`` (one config per panel,
keyed ``<panel type>!<id>``) and the ``layout`` tree of splits. The panel configs use
the keys of foxglove-sdk's `foxglove.layouts` models. Panels:

- 3D (left): the city, the airspace, the UAVs with their trails and plans, the ground
  truth, the companions' tracks and the spanning tree, seen from above the city in the
  ``enu`` frame (`foxglove_scene.FRAME`), the GPS fixes hidden until switched on;
- Map (top right): every vehicle's LocationFix and the city's GeoJSON;
- Plots (right): J_mGMC, the weak links, GMC and WCC, with the UAVs and for the ground
  alone, from ``/metrics``.

``python -m sitl_sim.harness.foxglove_layout > docs/foxglove/relay-mission.json``
rewrites the shipped file; a test checks that the two agree.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from sitl_sim.harness.foxglove_scene import FRAME, TOPICS

__all__ = ["mission_layout", "layout_json"]

_HIDDEN = ("/ground/fixes",)
_RED, _GREY, _BLUE, _GREEN = "#d62728", "#7f7f7f", "#1f77b4", "#2ca02c"


def _three_d() -> dict[str, Any]:
    scene_topics = [t for t in TOPICS if t not in ("/metrics", "/tf", "/map/city")]
    return {
        "cameraState": {"distance": 1900.0, "perspective": True, "phi": 55.0,
                        "thetaOffset": 30.0, "target": [0.0, 0.0, 0.0],
                        "targetOffset": [0.0, 0.0, 0.0],
                        "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0,
                        "near": 0.5, "far": 20000.0},
        "followTf": FRAME,
        "followMode": "follow-none",
        "scene": {"backgroundColor": "#15191e", "labelScaleFactor": 1.0},
        "transforms": {},
        "topics": {t: {"visible": t not in _HIDDEN} for t in scene_topics},
        "layers": {"grid": {"layerId": "foxglove.Grid", "instanceId": "grid", "visible": True,
                            "frameId": FRAME, "size": 2000.0, "divisions": 20,
                            "lineWidth": 1.0, "color": "#ffffff26",
                            "position": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0]}},
    }


def _plot(title: str, series: list[tuple[str, str, str]], *, step: bool = False
          ) -> dict[str, Any]:
    return {
        "title": title,
        "paths": [{"value": path, "enabled": True, "label": label, "color": colour,
                   "timestampMethod": "receiveTime",
                   "lineInterpolation": "step" if step else "linear"}
                  for path, label, colour in series],
        "showLegend": True, "legendDisplay": "floating", "showPlotValuesInLegend": True,
        "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
        "xAxisVal": "timestamp", "yAxisLabel": title,
    }


def mission_layout() -> dict[str, Any]:
    """The layout (module docstring) as a JSON object."""
    ids = {"3d": "3D!relay-scene", "map": "map!relay-map", "mgmc": "Plot!relay-mgmc",
           "weak": "Plot!relay-weak", "gmc": "Plot!relay-gmc-wcc"}
    config = {
        ids["3d"]: _three_d(),
        ids["map"]: {"layer": "map", "zoomLevel": 15, "disabledTopics": [],
                     "topicColors": {"/map/city": "#b0b0b8"}},
        ids["mgmc"]: _plot("J_mGMC (Eq. 16)", [
            ("/metrics.with_uavs.mgmc", "with UAVs", _RED),
            ("/metrics.ground_only.mgmc", "ground only", _GREY)]),
        ids["weak"]: _plot("weak links (W > W_d)", [
            ("/metrics.with_uavs.weak_links", "with UAVs", _RED),
            ("/metrics.ground_only.weak_links", "ground only", _GREY)], step=True),
        ids["gmc"]: _plot("GMC (Eq. 9), WCC (Eq. 11)", [
            ("/metrics.with_uavs.gmc", "GMC with UAVs", _BLUE),
            ("/metrics.ground_only.gmc", "GMC ground only", _GREY),
            ("/metrics.with_uavs.wcc", "WCC with UAVs", _GREEN),
            ("/metrics.ground_only.wcc", "WCC ground only", "#bcbd22")]),
    }
    plots = {"direction": "column", "splitPercentage": 50.0, "first": ids["mgmc"],
             "second": {"direction": "column", "splitPercentage": 50.0,
                        "first": ids["weak"], "second": ids["gmc"]}}
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "splitPercentage": 62.0, "first": ids["3d"],
                   "second": {"direction": "column", "splitPercentage": 38.0,
                              "first": ids["map"], "second": plots}},
    }


def layout_json() -> str:
    return json.dumps(mission_layout(), indent=2) + "\n"


if __name__ == "__main__":  # pragma: no cover
    sys.stdout.write(layout_json())
