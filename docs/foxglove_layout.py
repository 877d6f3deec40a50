"""Write docs/foxglove-layout.json: a Foxglove layout for the twin, live or from a log.

Run: ``.venv/bin/python docs/foxglove_layout.py``.  Built with the SDK's own layout types
(``foxglove.layouts``) from the topic and field names the log writes
(:mod:`twin.logs.run_log`), so a renamed field cannot leave the layout behind unnoticed
(``tests/test_foxglove.py`` rebuilds it and compares).  The same layout opens the live stream
(``--foxglove``) and a ``run.mcap``: both carry the same topics.

Left: the 3D panel on ``/linkage/scene`` (the rig's pose and the twin's deformed links, or a
simulated plant), looking down on the linkage's plane, and the Log panel on ``/twin/events``.
Right: the crank angle, C1 and C3 -- the rig's (solid), the twin's (dashed) and a simulated
plant's -- then the residuals, alpha in encoder sectors and C1, C3 in 1/m.
"""

from __future__ import annotations

import json
from pathlib import Path

import foxglove.layouts as fl

from twin.logs.run_log import PLANT_FIELDS, PREDICTION_FIELDS, RESIDUAL_FIELDS, RIG_FIELDS

OUT = Path(__file__).resolve().parent / "foxglove-layout.json"
RIG, TWIN, PLANT, RESIDUAL = ("/rig/measurement", "/twin/prediction", "/plant/measurement",
                              "/twin/residual")
RIG_COLOUR, TWIN_COLOUR, PLANT_COLOUR = "#1d1d1f", "#1f77b4", "#2ca02c"


def _series(topic: str, field: str, fields: tuple[str, ...], label: str, colour: str,
            style: str = "solid") -> fl.PlotSeries:
    if field not in fields:
        raise KeyError(f"{topic} has no field {field!r}")
    return fl.PlotSeries(value=f"{topic}.{field}", label=label, color=colour, line_style=style,
                         timestamp_method="receiveTime")


def _plot(title: str, unit: str, series: list[fl.PlotSeries]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, y_axis_label=unit, show_legend=True, legend_display="top", is_synced=True))


def _rig_vs_twin(title: str, unit: str, rig: str, twin: str, plant: str) -> fl.PlotPanel:
    return _plot(title, unit, [
        _series(RIG, rig, RIG_FIELDS, "rig, measured", RIG_COLOUR),
        _series(TWIN, twin, PREDICTION_FIELDS, "twin", TWIN_COLOUR, "dashed"),
        _series(PLANT, plant, PLANT_FIELDS, "plant (simulation)", PLANT_COLOUR)])


def layout() -> fl.Layout:
    """The layout (see the module docstring)."""
    scene = fl.ThreeDeePanel(title="linkage, true scale (the deflections are millimetres)",
                             config=fl.ThreeDeeConfig(
        fixed_frame="world",
        topics={"/linkage/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(perspective=False, phi=0.0, theta_offset=0.0,
                                            distance=1.6, target=(-0.1, 0.25, 0.0),
                                            target_offset=(0.0, 0.0, 0.0), fovy=45.0)))
    events = fl.LogPanel(title="divergence events", config=fl.LogConfig(
        topic_to_render="/twin/events", show_name=True, show_time=True))
    plots = [
        _rig_vs_twin("crank angle alpha", "rad", "alpha_rad", "twin_alpha_rad", "alpha_rad"),
        _rig_vs_twin("C1, crank curvature", "1/m", "c1_per_m", "twin_c1_per_m", "c1_per_m"),
        _rig_vs_twin("C3, follower curvature", "1/m", "c3_per_m", "twin_c3_per_m", "c3_per_m"),
        _plot("residual alpha (measured - predicted)", "encoder sectors", [
            _series(RESIDUAL, "residual_alpha_sectors", RESIDUAL_FIELDS, "alpha",
                    RIG_COLOUR)]),
        _plot("residuals C1, C3 (measured - predicted)", "1/m", [
            _series(RESIDUAL, "residual_c1_per_m", RESIDUAL_FIELDS, "C1", "#ff7f0e"),
            _series(RESIDUAL, "residual_c3_per_m", RESIDUAL_FIELDS, "C3", TWIN_COLOUR)]),
    ]
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=1, content=events)])
    right = fl.SplitContainer(direction="column",
                              items=[fl.SplitItem(content=p) for p in plots])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=left), fl.SplitItem(proportion=1, content=right)]))


def layout_text() -> str:
    """The layout file's text: the SDK's JSON, indented for people."""
    return json.dumps(json.loads(layout().to_json()), indent=1) + "\n"


if __name__ == "__main__":
    OUT.write_text(layout_text(), encoding="utf-8")
    print(f"wrote {OUT}")
