"""The channels of a run's log over time, laid out like Figs. 9-14 of [Trevisani 2003].

One figure of stacked panels on a shared time axis (rig time, s), as the paper compares the
prototype with the model: measured solid, computed (the twin) dashed.  Crank angle and its
reference (deg); C1 and C3 (1/m) as measured, as the twin had them and as a simulated plant had
them; the motor torque (N m); and, for a lockstep log, the twin's residuals -- alpha in encoder
sectors, raw and as a rolling RMS over :data:`RMS_WINDOW_S` (whole sectors flicker between -1 and
+1 around zero; the RMS shows the level), C1 and C3 in 1/m -- and its torque-disturbance
estimate (N m).  A panel is drawn only for what the log holds, so a ``twin step`` or
``twin simulate`` log gets the plant's channels.

Marked on every panel: each divergence event (one line per event; an event the rerun raised
again at the same time and with the same cause is one line, said to be both), the injected
fault (from the ``--fault`` options the run was started with), and the stretches where the
drive was stopped (frames with the drive disabled: the host's ``STOP`` on a silent rig, the
drive's watchdog, the start before the first enable).  The events are numbered on the top panel
and listed under the figure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hil.faults import FaultError, parse_faults
from twin.logs.reader import RunLog
from twin.logs.replay import topic_columns
from validation.paper import MOTOR_TORQUE_LIMIT_NM

RIG = {"color": "black", "lw": 1.0}
TWIN = {"color": "tab:blue", "lw": 1.0, "ls": "--"}
PLANT = {"color": "tab:green", "lw": 1.0}
REFERENCE = {"color": "0.45", "lw": 0.9, "ls": ":"}
EVENT = {"color": "tab:red", "lw": 1.0, "ls": "-", "alpha": 0.85}
RERUN_ONLY = {"color": "tab:purple", "lw": 1.1, "ls": (0, (4, 3)), "alpha": 0.9}
FAULT = {"color": "darkorange", "lw": 1.6, "ls": "-."}
STOPPED = {"color": "0.45", "alpha": 0.35, "lw": 0}
PANEL_HEIGHT_IN = 1.75
RMS_WINDOW_S = 0.1
SAME_EVENT_S = 2.5e-3      # a logged and a rerun event this close are the same (about a tick)
STOP_SEEN = 0.004          # a drive stop is drawn at least this share of the time axis wide


@dataclass(frozen=True)
class EventMark:
    """A divergence event to mark: rig time (s), a short label, and whether a rerun raised it."""

    t_s: float
    label: str
    rerun: bool = False


@dataclass(frozen=True)
class _Marked:
    """One event line: its time, label, and who raised it (``logged``, ``rerun`` or both)."""

    t_s: float
    label: str
    by: str


def merge_events(events: Sequence[EventMark]) -> list[_Marked]:
    """Logged and rerun events as one list in time order, an event both raised (same label,
    within :data:`SAME_EVENT_S`) once."""
    logged = [e for e in events if not e.rerun and math.isfinite(e.t_s)]
    rerun = [e for e in events if e.rerun and math.isfinite(e.t_s)]
    out, used = [], set()
    for e in logged:
        twin = next((i for i, r in enumerate(rerun) if i not in used and r.label == e.label
                     and abs(r.t_s - e.t_s) <= SAME_EVENT_S), None)
        if twin is not None:
            used.add(twin)
        out.append(_Marked(e.t_s, e.label, "logged and rerun" if twin is not None
                           else "logged"))
    out += [_Marked(r.t_s, r.label, "rerun") for i, r in enumerate(rerun) if i not in used]
    return sorted(out, key=lambda m: m.t_s)


def injected_faults(log: RunLog) -> list[tuple[float, str]]:
    """The faults the run's emulator was told to inject: (time s, text), from the run's
    command line (``--fault TEXT`` or ``--fault=TEXT``); none for a rig or a simulation."""
    words = log.metadata.get("run", {}).get("command_line", "").split()
    texts = [w.split("=", 1)[1] for w in words if w.startswith("--fault=")]
    texts += [b for a, b in zip(words, words[1:]) if a == "--fault"]
    try:
        plan = parse_faults(texts)
    except FaultError:
        return []
    faults = [*plan.physical, *(f for f in (plan.packet_loss, plan.delay, plan.silence) if f)]
    return sorted((f.at_s, f.text) for f in faults)


def stopped_spans(rig: dict[str, np.ndarray]) -> list[tuple[float, float]]:
    """(start, end) rig times (s) of the stretches of frames with the drive disabled."""
    if not rig:
        return []
    t, off = rig["t_s"], rig["drive_enabled"] == 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(int), [0]])))
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return [(float(t[a]) - period / 2, float(t[b - 1]) + period / 2)
            for a, b in zip(edges[::2], edges[1::2])]


def rolling_rms(t_s: np.ndarray, y: np.ndarray, window_s: float) -> np.ndarray:
    """RMS of ``y`` over the frames in the trailing ``window_s`` (NaN values left out)."""
    valid = np.isfinite(y)
    sq = np.concatenate([[0.0], np.cumsum(np.where(valid, y, 0.0) ** 2)])
    count = np.concatenate([[0], np.cumsum(valid)])
    start = np.searchsorted(t_s, t_s - window_s, side="right")
    idx = np.arange(1, t_s.size + 1)
    n = count[idx] - count[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt((sq[idx] - sq[start]) / n)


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
    reference = rig.get("reference_rad", plant.get("reference_rad"))
    source = rig or plant
    if reference is not None and np.isfinite(reference).any():
        alpha.append((source["t_s"], _deg(reference), "reference", REFERENCE))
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
        t, raw = residual["t_s"], residual["residual_alpha_sectors"]
        panels.append(("residual alpha (sectors)", 2.0, [
            (t, raw, "raw (whole sectors)", {"color": "0.7", "lw": 0.6}),
            (t, rolling_rms(t, raw, RMS_WINDOW_S), f"RMS over {RMS_WINDOW_S:g} s",
             {"color": "black", "lw": 1.3})]))
        panels.append(("residual C1, C3 (1/m)", 1e-4,
                       [(t, residual["residual_c1_per_m"], "C1", {"color": "tab:orange",
                                                                  "lw": 0.9}),
                        (t, residual["residual_c3_per_m"], "C3", {"color": "tab:blue",
                                                                  "lw": 0.9})]))
        panels.append(("torque disturbance (N m)", 0.01,
                       [(t, residual["torque_disturbance_nm"], "twin's estimate", RIG)]))
    return [p for p in panels if p[2]]


def run_figure(log: RunLog, events: Sequence[EventMark] = (), title: str = "") -> Figure:
    """The run's channels over time, its events, fault and stops marked (an Agg-ready
    ``Figure``)."""
    panels = _panels(log) or [("no channels in the log", 1.0, [])]
    marked = merge_events(events)
    faults = injected_faults(log)
    stops = stopped_spans(topic_columns(log, "/rig/measurement"))
    n_notes = len(marked) + len(faults) + bool(stops)
    notes_in = 0.25 + 0.17 * n_notes if n_notes else 0.0
    fig = Figure(figsize=(12, 1.0 + PANEL_HEIGHT_IN * len(panels) + notes_in))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    t_end = max((float(t[-1]) for _, _, curves in panels for t, *_ in curves if len(t)),
                default=0.0) or 1.0
    seen = STOP_SEEN * t_end           # a stop of a few frames, widened to be seen
    for ax, (label, span, curves) in zip(axes, panels):
        for t, y, legend, style in curves:
            ax.plot(t, y, label=legend, **style)
        if label.startswith("motor torque") and curves:
            peak = max(float(np.nanmax(np.abs(y))) for _, y, _, _ in curves)
            if peak > 0.8 * MOTOR_TORQUE_LIMIT_NM:
                for sign in (1, -1):
                    ax.axhline(sign * MOTOR_TORQUE_LIMIT_NM, color="0.3", lw=0.8, ls="-.",
                               label=f"motor limits \u00b1{MOTOR_TORQUE_LIMIT_NM:g} N m"
                               if sign > 0 else None)
        _keep_span(ax, curves, span)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.set_ylabel(label, fontsize=8.5)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        for a, b in stops:
            pad = max(0.0, seen - (b - a)) / 2.0
            ax.axvspan(a - pad, b + pad, **STOPPED)
        for t_fault, _ in faults:
            ax.axvline(t_fault, **FAULT)
        for mark in marked:
            ax.axvline(mark.t_s, **(RERUN_ONLY if mark.by == "rerun" else EVENT))
        if curves:
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7,
                      frameon=False, borderaxespad=0.0)
    _number_events(axes[0], marked)
    lockstep = bool(log.on("/twin/residual"))
    axes[-1].set_xlabel("t, rig clock (s)" if lockstep else "t (s)")
    axes[-1].set_xlim(0.0, t_end)
    if n_notes:
        _notes(fig, marked, faults, stops, notes_in)
    fig.suptitle(title or "run", fontsize=10)
    fig.tight_layout(rect=(0.0, notes_in / fig.get_figheight(), 1.0, 1.0))
    return fig


def _keep_span(ax, curves, span: float) -> None:
    """Widen the y range about its middle to at least ``span`` (the panel's unit)."""
    values = np.concatenate([y[np.isfinite(y)] for _, y, _, _ in curves] or [np.zeros(1)])
    if values.size and np.ptp(values) < span:
        mid = 0.5 * (values.min() + values.max())
        ax.set_ylim(mid - 0.6 * span, mid + 0.6 * span)


def _number_events(ax, marked: Sequence[_Marked]) -> None:
    """Each event's number at the top of its line in the top panel."""
    for n, mark in enumerate(marked, start=1):
        style = RERUN_ONLY if mark.by == "rerun" else EVENT
        ax.annotate(str(n), (mark.t_s, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 2), textcoords="offset points", ha="center", va="bottom",
                    fontsize=7.5, color=style["color"], fontweight="bold")


def _notes(fig: Figure, marked, faults, stops, height_in: float) -> None:
    """What the vertical marks are, one line each, under the panels."""
    lines = []
    for n, mark in enumerate(marked, start=1):
        lines.append((f"{n}  t = {mark.t_s:.3f} s  {mark.label}  ({mark.by})",
                      RERUN_ONLY if mark.by == "rerun" else EVENT))
    for t_fault, text in faults:
        lines.append((f"injected fault {text} (at {t_fault:g} s, emulator time)", FAULT))
    if stops:
        lines.append((f"drive stopped (disabled, brake on): {len(stops)} stretch"
                      f"{'es' if len(stops) > 1 else ''}, "
                      f"{sum(b - a for a, b in stops):.3f} s in all (grey; the shortest "
                      f"widened to be seen)", {"color": "0.55"}))
    y_in = height_in - 0.2
    for text, style in lines:
        y = y_in / fig.get_figheight()
        colour = style.get("color", "black")
        fig.text(0.02, y, "\u2014", color=colour, fontsize=9, va="center", fontweight="bold")
        fig.text(0.04, y, text, fontsize=7.5, va="center")
        y_in -= 0.17


def write_run_figure(log: RunLog, events: Sequence[EventMark], path: Path, title: str = ""
                     ) -> Path:
    """Render :func:`run_figure` to ``path`` (PNG) with the Agg canvas; returns the path."""
    fig = run_figure(log, events, title)
    fig.savefig(path, dpi=110)
    return Path(path)
