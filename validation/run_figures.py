"""The channels of a run's log over time, like Figs. 5-14 of [Trevisani 2003], events marked.

One figure of stacked panels on a shared time axis (rig time, s): crank angle and its reference
(deg); C1 and C3 (1/m) as measured, as the twin had them and as the simulated plant had them;
the motor torque (N m); and, for a lockstep log, the twin's residuals (alpha in encoder
sectors, C1 and C3 in 1/m) and its torque-disturbance estimate (N m).  A panel is drawn only
for what the log holds, so a ``twin step`` or ``twin simulate`` log gets the plant's channels.
Divergence events are vertical lines through every panel, labelled in the top one: logged
events solid, a rerun's dashed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from twin.logs.reader import RunLog
from twin.logs.replay import topic_columns
from validation.paper import MOTOR_TORQUE_LIMIT_NM

RIG = {"color": "black", "lw": 1.0}
TWIN = {"color": "tab:blue", "lw": 1.0, "ls": "--"}
PLANT = {"color": "tab:green", "lw": 1.0}
REFERENCE = {"color": "0.45", "lw": 0.9, "ls": ":"}
LOGGED_EVENT = {"color": "tab:red", "lw": 1.0, "ls": "-", "alpha": 0.8}
RERUN_EVENT = {"color": "tab:purple", "lw": 1.2, "ls": (0, (4, 3)), "alpha": 0.9}
PANEL_HEIGHT_IN = 1.75


@dataclass(frozen=True)
class EventMark:
    """A divergence event to mark: rig time (s), a short label, and whether a rerun raised it."""

    t_s: float
    label: str
    rerun: bool = False


def _deg(rad: np.ndarray) -> np.ndarray:
    return np.degrees(rad)


def _panels(log: RunLog
            ) -> list[tuple[str, float, list[tuple[np.ndarray, np.ndarray, str, dict]]]]:
    """(y label, smallest y span shown, [(t, y, legend, style), ...]) per panel, for what the
    log holds.  The span keeps a constant signal (a rest pose) from being drawn as noise."""
    rig = topic_columns(log, "/rig/measurement")
    plant = topic_columns(log, "/plant/measurement")
    twin = topic_columns(log, "/twin/prediction")
    residual = topic_columns(log, "/twin/residual")
    command = topic_columns(log, "/controller/command")
    measured = "rig, measured" if twin else "measured (simulated sensors)"
    panels = []

    def curves(field, rig_field=None, twin_field=None, scale=lambda y: y):
        out = []
        if rig and rig_field:
            out.append((rig["t_s"], scale(rig[rig_field]), measured, RIG))
        if plant:
            out.append((plant["t_s"], scale(plant[field]), "plant (simulated)", PLANT))
        if twin and twin_field:
            out.append((twin["t_s"], scale(twin[twin_field]), "twin", TWIN))
        return out

    alpha = curves("alpha_rad", "alpha_rad", "twin_alpha_rad", _deg)
    if rig and np.isfinite(rig["reference_rad"]).any():
        alpha.append((rig["t_s"], _deg(rig["reference_rad"]), "reference", REFERENCE))
    panels.append(("crank angle alpha (deg)", 1.0, alpha))
    panels.append(("C1, crank (1/m)", 1e-3, curves("c1_per_m", "c1_per_m", "twin_c1_per_m")))
    panels.append(("C3, follower (1/m)", 1e-3,
                   curves("c3_per_m", "c3_per_m", "twin_c3_per_m")))
    torque = []
    if rig:
        torque.append((rig["t_s"], rig["applied_torque_nm"], "applied (DAC code)", RIG))
    elif plant:
        torque.append((plant["t_s"], plant["torque_nm"], "applied", PLANT))
    if command and rig and not np.array_equal(command["torque_nm"], rig["applied_torque_nm"]):
        torque.append((command["t_s"], command["torque_nm"], "commanded", TWIN))
    panels.append(("motor torque M (N m)", 0.1, torque))
    if residual:
        t = residual["t_s"]
        panels.append(("residual alpha (sectors)", 2.0,
                       [(t, residual["residual_alpha_sectors"], "alpha", RIG)]))
        panels.append(("residual C1, C3 (1/m)", 1e-4,
                       [(t, residual["residual_c1_per_m"], "C1", {"color": "tab:orange",
                                                                  "lw": 0.9}),
                        (t, residual["residual_c3_per_m"], "C3", {"color": "tab:blue",
                                                                  "lw": 0.9})]))
        panels.append(("torque disturbance (N m)", 0.01,
                       [(t, residual["torque_disturbance_nm"], "twin's estimate", RIG)]))
    return [p for p in panels if p[2]]


def run_figure(log: RunLog, events: Sequence[EventMark] = (), title: str = "") -> Figure:
    """The run's channels over time with ``events`` marked (an Agg-ready ``Figure``)."""
    panels = _panels(log)
    if not panels:
        panels = [("no channels in the log", 1.0, [])]
    fig = Figure(figsize=(12, 1.0 + PANEL_HEIGHT_IN * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    t_end = 0.0
    for ax, (label, span, curves) in zip(axes, panels):
        for t, y, legend, style in curves:
            ax.plot(t, y, label=legend, **style)
            t_end = max(t_end, float(t[-1]) if len(t) else 0.0)
        if label.startswith("motor torque") and curves:
            peak = max(float(np.nanmax(np.abs(y))) for _, y, _, _ in curves)
            if peak > 0.8 * MOTOR_TORQUE_LIMIT_NM:
                ax.axhline(MOTOR_TORQUE_LIMIT_NM, color="0.3", lw=0.8, ls="-.",
                           label=f"motor limit {MOTOR_TORQUE_LIMIT_NM:g} N m")
        _keep_span(ax, curves, span)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.set_ylabel(label, fontsize=8.5)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        if curves:
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7,
                      frameon=False, borderaxespad=0.0)
        for mark in events:
            if math.isfinite(mark.t_s):
                ax.axvline(mark.t_s, **(RERUN_EVENT if mark.rerun else LOGGED_EVENT))
    _label_events(axes[0], events)
    lockstep = bool(log.on("/twin/residual"))
    axes[-1].set_xlabel("t, rig clock (s)" if lockstep else "t (s)")
    axes[-1].set_xlim(0.0, t_end if t_end > 0 else 1.0)
    if events:
        fig.legend(handles=_event_handles(axes[0], events), loc="lower left", fontsize=7.5,
                   ncol=2, frameon=False, bbox_to_anchor=(0.06, 0.0))
    fig.suptitle(title or "run", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.03 if events else 0.0, 1.0, 1.0))
    return fig


def _keep_span(ax, curves, span: float) -> None:
    """Widen the y range about its middle to at least ``span`` (the panel's unit)."""
    values = np.concatenate([y[np.isfinite(y)] for _, y, _, _ in curves] or [np.zeros(1)])
    if values.size and np.ptp(values) < span:
        mid = 0.5 * (values.min() + values.max())
        ax.set_ylim(mid - 0.6 * span, mid + 0.6 * span)


def _label_events(ax, events: Sequence[EventMark]) -> None:
    """Each event's label along its line from the top of the panel: a logged event's to the
    right of the line, a rerun's to the left (so a rerun that agrees reads as a pair)."""
    for mark in events:
        if not math.isfinite(mark.t_s):
            continue
        style = RERUN_EVENT if mark.rerun else LOGGED_EVENT
        ax.annotate(mark.label, (mark.t_s, 0.97), xycoords=("data", "axes fraction"),
                    xytext=(-2 if mark.rerun else 2, 0), textcoords="offset points",
                    rotation=90, va="top", ha="right" if mark.rerun else "left", fontsize=7,
                    color=style["color"],
                    bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 0.5})


def _event_handles(ax, events: Sequence[EventMark]) -> list:
    handles = []
    for rerun, text in ((False, "logged event"), (True, "rerun event")):
        if any(m.rerun == rerun for m in events):
            style = RERUN_EVENT if rerun else LOGGED_EVENT
            handles.append(ax.plot([], [], label=text, **style)[0])
    return handles


def write_run_figure(log: RunLog, events: Sequence[EventMark], path: Path, title: str = ""
                     ) -> Path:
    """Render :func:`run_figure` to ``path`` (PNG) with the Agg canvas; returns the path."""
    fig = run_figure(log, events, title)
    fig.savefig(path, dpi=110)
    return Path(path)
