"""Figures like Figs. 5-8 of [Trevisani 2003]: crank angle, C1, C3 and torque of the step
experiment with (solid) and without (dashed) vibration control, Table 4 values marked."""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure

from twin.loop.experiments import PAPER_STEP, StepRun
from twin.loop.metrics import RISE_LEVELS, SETTLING_BAND, first_crossing_s, step_run_features
from validation.paper import MOTOR_TORQUE_LIMIT_NM, TABLE4_NUMERICAL

STEP_AMPLITUDE_DEG = PAPER_STEP.amplitude_deg
STEP_TIME_S = PAPER_STEP.step_time_s

# Section 6: with vibration control the fundamental oscillations are "damped in about 0.25 s".
PAPER_DAMPING_TIME_S = 0.25
CURVATURE_WINDOW_S = 0.6     # the paper's shorter time scale for Figs. 6-7

WITH = {"color": "tab:blue", "ls": "-", "lw": 1.3}
WITHOUT = {"color": "tab:orange", "ls": "--", "lw": 1.1}
PAPER = {"color": "black", "lw": 0.9}


ENGINE_NAMES = {"erls": "ERLS", "exudyn": "Exudyn"}


def _label(run: StepRun) -> str:
    engine = ENGINE_NAMES.get(run.engine, run.engine)
    return f"{engine}, {'with' if run.vibration_control else 'without'} vibration control"


def _feature_text(run: StepRun) -> str:
    f = step_run_features(run)
    return (f"{'with' if run.vibration_control else 'without'}: overshoot {f.overshoot_deg:.2f} deg"
            f" ({f.overshoot_pct:.2f} %), settling {f.settling_time_s:.3f} s, "
            f"rise {f.rise_time_s:.3f} s, response {f.response_time_s:.3f} s")


def alpha_figure(runs: list[StepRun], path: Path) -> Path:
    """Fig. 5: crank angle; Table 4's peak, 5 % band, settling, rise and response marked."""
    p = TABLE4_NUMERICAL
    amp = STEP_AMPLITUDE_DEG
    fig = Figure(figsize=(9, 5.5))
    ax = fig.subplots()
    ref = runs[0].columns()
    ax.plot(ref["t_s"], [math.degrees(a) for a in ref["reference_rad"]], color="0.5", lw=0.8,
            ls=":", label="reference")
    for run in runs:
        c = run.columns()
        ax.plot(c["t_s"], [math.degrees(a) for a in c["alpha_rad"]],
                **(WITH if run.vibration_control else WITHOUT), label=_label(run))
    ax.axhspan(amp * (1 - SETTLING_BAND), amp * (1 + SETTLING_BAND), color="0.85",
               label="+-5 % band")
    ax.axhline(amp + p.overshoot_deg, **PAPER, ls="-.",
               label=f"Table 4 peak: 45 + {p.overshoot_deg} deg ({p.overshoot_pct} %)")
    ax.axvline(STEP_TIME_S + p.settling_time_s, **PAPER, ls="--",
               label=f"Table 4 settling: {p.settling_time_s} s after the step")
    ax.plot([STEP_TIME_S + p.response_time_s], [0.5 * amp], "kx", ms=9, mew=2,
            label=f"Table 4 response (50 %): {p.response_time_s} s")
    main = next((r for r in runs if r.vibration_control), runs[0]).columns()
    y = (main["alpha_rad"] - ref["reference_rad"][0]) / math.radians(amp)
    t10 = first_crossing_s(main["t_s"], y, RISE_LEVELS[0], STEP_TIME_S)
    ax.plot([t10, t10 + p.rise_time_s], [RISE_LEVELS[1] * amp] * 2, "k|-", ms=10,
            label=f"Table 4 rise (10-90 %): {p.rise_time_s} s, from this run's 10 % instant")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("crank angle alpha (deg)")
    ax.set_title("Step response of the crank angle (cf. Fig. 5)")
    ax.set_xlim(0.0, ref["t_s"][-1])
    ax.set_ylim(-3.0, amp * 1.35)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.text(0.01, 0.98, "\n".join(_feature_text(r) for r in runs), transform=ax.transAxes,
            va="top", fontsize=7.5, family="monospace",
            bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9})
    return _save(fig, path)


def curvature_figure(runs: list[StepRun], channel: int, path: Path) -> Path:
    """Figs. 6-7: C1 or C3 over the first 0.6 s; the paper's ~0.25 s damping time marked."""
    key = f"c{channel}_per_m"
    link = {1: "crank", 3: "follower"}[channel]
    fig = Figure(figsize=(9, 4.5))
    ax = fig.subplots()
    for run in runs:
        c = run.columns()
        sel = c["t_s"] <= CURVATURE_WINDOW_S
        ax.plot(c["t_s"][sel], c[key][sel], **(WITH if run.vibration_control else WITHOUT),
                label=_label(run))
    ax.axvline(STEP_TIME_S, color="0.5", lw=0.8, ls=":", label="reference step")
    ax.axvline(STEP_TIME_S + PAPER_DAMPING_TIME_S, **PAPER, ls="--",
               label=f"paper: damped ~{PAPER_DAMPING_TIME_S} s after the step (section 6)")
    for run in runs:
        decay = getattr(step_run_features(run), f"c{channel}_decay_s")
        if run.vibration_control and math.isfinite(decay):
            ax.axvline(STEP_TIME_S + decay, color=WITH["color"], lw=0.8, ls="-.",
                       label=f"this run: below 10 % of its envelope after {decay:.3f} s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"C{channel}, {link} curvature (1/m)")
    ax.set_title(f"{link.capitalize()} curvature at its gauge (cf. Fig. {5 + (channel + 1) // 2})")
    ax.set_xlim(0.0, CURVATURE_WINDOW_S)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def torque_figure(runs: list[StepRun], path: Path) -> Path:
    """Fig. 8: motor torque; both motor limits (+-11 N m) drawn, the legend where neither the
    limits nor the torque are (below zero, late in the run)."""
    fig = Figure(figsize=(9, 4.5))
    ax = fig.subplots()
    for run in runs:
        c = run.columns()
        ax.plot(c["t_s"], c["torque_nm"], **(WITH if run.vibration_control else WITHOUT),
                label=f"{_label(run)} (peak {step_run_features(run).peak_torque_nm:.2f} N m)")
    for sign in (1, -1):
        ax.axhline(sign * MOTOR_TORQUE_LIMIT_NM, **PAPER, ls="--",
                   label=f"motor limits \u00b1{MOTOR_TORQUE_LIMIT_NM:g} N m (section 5)"
                   if sign > 0 else None)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("motor torque M (N m)")
    ax.set_title("Driving torque (cf. Fig. 8)")
    ax.set_xlim(0.0, runs[0].columns()["t_s"][-1])
    ax.set_ylim(-MOTOR_TORQUE_LIMIT_NM * 1.15, MOTOR_TORQUE_LIMIT_NM * 1.15)
    ax.grid(alpha=0.3)
    ax.legend(loc="center right", bbox_to_anchor=(1.0, 0.3), fontsize=8)
    return _save(fig, path)


def step_figures(runs: list[StepRun], out_dir: Path) -> list[Path]:
    """The four figures of the step experiment into ``out_dir``; their paths."""
    return [alpha_figure(runs, out_dir / "fig5_alpha.png"),
            curvature_figure(runs, 1, out_dir / "fig6_c1.png"),
            curvature_figure(runs, 3, out_dir / "fig7_c3.png"),
            torque_figure(runs, out_dir / "fig8_torque.png")]


def _save(fig: Figure, path: Path) -> Path:
    """Render with the Agg canvas (no pyplot, no display)."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path
