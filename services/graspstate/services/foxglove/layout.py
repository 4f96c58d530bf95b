"""The Foxglove layout of ``docs/foxglove/graspstate_layout.json``: a 3D panel in the palm frame,
the camera image with its overlays, and plots of the errors and the NEES.

``python -m graspstate.services.foxglove.layout > docs/foxglove/graspstate_layout.json`` writes
it (a test checks the file against this module). The panels' settings are built with the SDK's
own layout types (``foxglove.layouts``, so the field names are the app's) and written in the
layout file format that Foxglove's "Import from file..." reads and "Export..." writes:
``configById`` (panel id ``<Type>!<name>`` -> settings), ``layout`` (the split tree of panel
ids), ``globalVariables``, ``userNodes``, ``playbackConfig``.

Topics and message paths are those of :mod:`graspstate.services.foxglove.core` for the three
default modes; the metrics are ``foxglove.JointStates`` used as named scalars, so a value is
``/metrics/<mode>.joints[:]{name=="pos_err_mm"}.position``.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import foxglove.layouts as fl

from graspstate.common.evaluation import DEFAULT_MODES
from graspstate.services.foxglove.core import PALM, mode_name
from graspstate.services.foxglove.scene import mode_rgba

THREE_D = "3D!graspstate"
IMAGE = "Image!graspstate"
PLOT_ERRORS = "Plot!errors"
PLOT_NEES = "Plot!nees"
CAMERA = "main"


def _hex(rgba: tuple[float, float, float, float]) -> str:
    return "#" + "".join(f"{round(255 * v):02x}" for v in rgba[:3])


def _config(panel: fl.BasePanel) -> dict[str, Any]:
    """A panel's settings as the app stores them (the SDK's serialisation of its config)."""
    return dict(json.loads(fl.Layout(content=panel).to_json())["content"].get("config", {}))


def metric_path(mode: str, name: str) -> str:
    """The message path of metric ``name`` (core.METRICS) of estimator mode ``mode``."""
    return f'/metrics/{mode_name(mode)}.joints[:]{{name=="{name}"}}.position'


def _series(mode: str, name: str, label: str, dashed: bool = False) -> fl.PlotSeries:
    return fl.PlotSeries(value=metric_path(mode, name), label=label, enabled=True,
                         color=_hex(mode_rgba(mode)), timestamp_method="receiveTime",
                         line_style="dashed" if dashed else "solid")


def panels() -> dict[str, dict[str, Any]]:
    """Panel id -> settings."""
    modes = [m.value for m in DEFAULT_MODES]
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        "/scene/hand": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/scene/object_truth": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/scene/contacts/kinematics": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/scene/contacts/torque": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
    }
    for mode in modes:  # the full estimator shown, the others listed but switched off
        on = mode == "joints+torque"
        topics[f"/scene/object_estimate/{mode_name(mode)}"] = (
            fl.BaseRendererSceneUpdateTopicSettings(visible=on))
        topics[f"/scene/contacts/{mode_name(mode)}"] = (
            fl.BaseRendererSceneUpdateTopicSettings(visible=on))
    three_d = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf=PALM, follow_mode="follow-pose", topics=topics,
        layers={"grid": fl.BaseRendererGridLayerSettings(
            visible=True, layer_id="foxglove.Grid", instance_id="grid", label="Grid",
            frame_id=PALM, size=0.5, divisions=10, line_width=1, color="#248eff",
            position=(0.0, 0.0, -0.1), rotation=(0.0, 0.0, 0.0), order=1)},
        camera_state=fl.ThreeDeeCameraState(
            distance=0.6, perspective=True, phi=60.0, theta_offset=45.0,
            target=(0.0, 0.0, 0.0), target_offset=(0.0, 0.0, 0.08),
            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.005, far=50.0)))
    image = fl.ImagePanel(config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
        image_topic=f"/camera/{CAMERA}/image", calibration_topic=f"/camera/{CAMERA}/calibration",
        annotations={f"/camera/{CAMERA}/annotations": fl.ImageAnnotationSettings(visible=True),
                     f"/camera/{CAMERA}/features": fl.ImageAnnotationSettings(visible=True)})))
    errors = fl.PlotPanel(config=fl.PlotConfig(
        paths=[_series(m, "pos_err_mm", f"{m} position [mm]") for m in modes]
        + [_series(m, "rot_err_deg", f"{m} rotation [deg]", dashed=True) for m in modes],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp",
        y_axis_label="error vs truth (mm, deg)"))
    nees = fl.PlotPanel(config=fl.PlotConfig(
        paths=[_series(m, "nees", f"{m} NEES") for m in modes if m != "rigid"]
        + [_series(m, "health_level", f"{m} health (0 ok, 1 degraded, 2 lost)", dashed=True)
           for m in modes if m != "rigid"],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp",
        y_axis_label="NEES (6-D pose), health"))
    out = {THREE_D: _config(three_d), IMAGE: _config(image), PLOT_ERRORS: _config(errors),
           PLOT_NEES: _config(nees)}
    out[PLOT_ERRORS]["title"] = "Errors against the truth"
    out[PLOT_NEES]["title"] = "NEES and health"
    return out


def layout() -> dict[str, Any]:
    """The whole layout file: 3D on the left, the image over the two plots on the right."""
    return {
        "configById": panels(),
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row", "splitPercentage": 55, "first": THREE_D,
            "second": {"direction": "column", "splitPercentage": 50, "first": IMAGE,
                       "second": {"direction": "column", "splitPercentage": 50,
                                  "first": PLOT_ERRORS, "second": PLOT_NEES}},
        },
    }


def layout_json() -> str:
    """The layout file's text (2-space indent, a final newline)."""
    return json.dumps(layout(), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
