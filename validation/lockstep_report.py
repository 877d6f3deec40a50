"""What a lockstep run says: the rig's and the twin's step features, residuals, events, timing.

Pure functions over a :class:`~twin.lockstep.rig_run.RigRun` and the counters of the link.
"""

from __future__ import annotations

import math

import numpy as np

from twin.lockstep.rig_run import RigRun
from twin.loop.metrics import response_features
from validation.paper import table4_rows

STEP_WINDOW_S = (0.0, 2.1)       # the first +45 deg step, until the reference goes back


def step_features_of(run: RigRun, who: str, n_detrend_samples: int) -> dict:
    """Table 4 features of the first step, from the rig's frames or the twin's signals.

    The keys are those of ``twin step --json`` (features, status, engine).
    """
    t = run.column("t_s")
    sel = (t >= STEP_WINDOW_S[0]) & (t < STEP_WINDOW_S[1])
    if sel.sum() < 100:
        return {"status": "incomplete", "message": "the run did not cover the first step",
                "engine": who, "vibration_control": True}
    prefix = "rig" if who == "rig" else "twin"
    reference = run.column("reference_rad")[sel]
    f = response_features(t[sel], run.column(f"{prefix}_alpha_rad")[sel],
                          run.column(f"{prefix}_c1_per_m")[sel],
                          run.column(f"{prefix}_c3_per_m")[sel],
                          run.column("applied_torque_nm")[sel], 0.1, float(reference[0]),
                          float(reference[-1]), n_detrend_samples)
    return {**vars(f), "status": "completed", "message": "", "engine": who,
            "vibration_control": True}


def residual_rms(run: RigRun, learn_s: float) -> dict[str, float]:
    """RMS of each residual after the learning window: alpha (sectors), C1, C3 (1/m), torque
    disturbance (N m), on the frames where the twin tracked."""
    t = run.column("t_s")
    sel = (t >= learn_s) & (run.column("tracking") > 0.5)
    names = {"alpha_sectors": "residual_alpha_sectors", "c1_per_m": "residual_c1_per_m",
             "c3_per_m": "residual_c3_per_m", "torque_nm": "torque_disturbance_nm"}
    if not sel.any():
        return {k: math.nan for k in names}
    return {k: float(np.sqrt(np.mean(run.column(c)[sel] ** 2))) for k, c in names.items()}


def compute_ms(run: RigRun, host_compute_us: tuple[float, float]) -> dict[str, float]:
    """Per-frame compute (ms): twin + monitor + the log and view feeds, p50 and p99.

    ``host_compute_us`` is the adapter's frame-arrival-to-command time (p50, p99) in control
    mode (it holds the controller and the twin of the previous frame's tail), NaN in observe mode.
    """
    us = run.column("compute_us")
    twin = np.percentile(us, [50, 99]) if us.size else [math.nan, math.nan]
    return {"p50": float(twin[0]) * 1e-3, "p99": float(twin[1]) * 1e-3,
            "host_command_p50": host_compute_us[0] * 1e-3,
            "host_command_p99": host_compute_us[1] * 1e-3}


def step_table(rig: dict, twin: dict) -> str:
    """Rig and twin step features beside both rows of Table 4."""
    lines = [f"{'first step (times from 0.1 s)':<26}{'rig':>10}{'twin':>10}"
             f"{'T4 num':>10}{'T4 exp':>10}"]
    if rig.get("status") != "completed" or twin.get("status") != "completed":
        return lines[0] + "\n  (the run did not cover the first step)"
    for (name, r, num, exp), (_, w, _, _) in zip(table4_rows(rig), table4_rows(twin)):
        cells = "".join(f"{v:>10.4g}" if v is not None else f"{'-':>10}" for v in (num, exp))
        lines.append(f"  {name:<24}{r:>10.4g}{w:>10.4g}{cells}")
    return "\n".join(lines)


SLIP_SHARE = 0.01
"""Emulator overruns or slips above this share of its ticks are reported."""
SUPERSEDED_SHARE = 0.01
"""Frames superseded (a newer one was waiting when the host was ready) above this share of the
frames received are reported."""
LATE_SHARE = 1e-3
"""Late commands above this share of the commands are reported: issue 9's bound for a host
that keeps up (at most 0.1 % of the answers after the rig's 1 ms window)."""


def real_time_report(frames: dict, commands_sent: int, emulator: dict) -> dict:
    """Whether the run kept real time, from its counts: what went beyond its bound, and why.

    ``frames`` is the summary's frame counts (``received``, ``superseded``, ``late``),
    ``emulator`` the emulator's summary (empty for a rig).  Returns ``{"too_busy": bool,
    "findings": [{"what", "count", "of", "share", "bound", "text"}]}``: overruns and slips of the
    emulator's ticks, frames superseded, commands late -- each beyond its bound is a finding, and
    any finding means the machine was too busy for real time.
    """
    checks = [("overruns", emulator.get("overruns", 0), emulator.get("ticks", 0), SLIP_SHARE,
               "the emulator's ticks ended after their slot"),
              ("slips", emulator.get("slips", 0), emulator.get("ticks", 0), SLIP_SHARE,
               "the emulator's clock slipped (its process was held up past the command "
               f"window; {emulator.get('slipped_s', 0.0):.3f} s in all)"),
              ("superseded", frames.get("superseded", 0), frames.get("received", 0),
               SUPERSEDED_SHARE, "frames were superseded (the host was late: a newer one "
               "was waiting)"),
              ("late_commands", frames.get("late", 0), commands_sent, LATE_SHARE,
               "commands left more than 1 ms after their frame")]
    findings = []
    for what, count, total, bound, why in checks:
        share = count / total if total else 0.0
        if share > bound:
            findings.append({"what": what, "count": int(count), "of": int(total),
                             "share": share, "bound": bound,
                             "text": f"{count} of {total} ({share:.1%}, above "
                                     f"{bound:.1%}): {why}"})
    return {"too_busy": bool(findings), "findings": findings}
