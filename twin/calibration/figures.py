"""Rig against twin before and after calibration (PNG): each segment's crank angle and
curvatures, whole and zoomed on the vibrations after the move."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from twin.calibration.logs import CalibrationData

MAX_SEGMENTS = 4
ZOOM_S = 0.15
_LABELS = ("alpha (deg)", "C1 (1/m)", "C3 (1/m)")


def rig_vs_twin(data: CalibrationData, before: Sequence[np.ndarray],
                after: Sequence[np.ndarray], path: Path, zoom_s: float | None = None) -> Path:
    """One column per segment (the first :data:`MAX_SEGMENTS`), rows alpha, C1, C3: the rig's
    frames, the twin of the base spec and the calibrated twin (``zoom_s``: only the first
    seconds after the move's start)."""
    segments = data.segments[:MAX_SEGMENTS]
    n = len(segments)
    fig = Figure(figsize=(4.2 * n, 8.0), layout="constrained")
    axes = fig.subplots(3, n, squeeze=False)
    T = data.sampling_time_s
    sector_deg = 360.0 / data.signals.encoder_sectors_per_rev
    for col, (segment, b, a) in enumerate(zip(segments, before, after)):
        t = segment.t0_s + T * np.arange(1, segment.n_ticks + 1)
        keep = t <= segment.t0_s + zoom_s if zoom_s else np.ones(t.size, bool)
        for row in range(3):
            scale = sector_deg if row == 0 else 1.0
            ax = axes[row, col]
            ax.plot(t[keep], segment.measured[keep, row] * scale, ".", color="0.2",
                    markersize=2.5, label="rig")
            ax.plot(t[keep], b[keep, row] * scale, "-", color="tab:red", lw=1.0,
                    label="twin, base spec")
            ax.plot(t[keep], a[keep, row] * scale, "-", color="tab:blue", lw=1.0,
                    label="twin, calibrated")
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(_LABELS[row])
            if row == 0:
                ax.set_title(f"{segment.log} segment {segment.index} (t0 {segment.t0_s:.2f} s)",
                             fontsize=9)
            if row == 2:
                ax.set_xlabel("rig time (s)")
    axes[0, 0].legend(fontsize=8, loc="best")
    kind = f"first {1e3 * zoom_s:.0f} ms of each move" if zoom_s else "whole segments"
    fig.suptitle(f"rig vs twin before and after calibration ({kind})")
    fig.savefig(path, dpi=110)
    return path


def residual_bars(summary: dict, path: Path) -> Path:
    """Fit residual RMS per channel and segment, before and after (one panel per channel)."""
    before, after = summary["segments"]["before"], summary["segments"]["after"]
    units = summary["residual_rms"]["units"]
    fig = Figure(figsize=(10.0, 3.4), layout="constrained")
    axes = fig.subplots(1, 3)
    x = np.arange(len(before))
    for ax, name in zip(axes, ("alpha", "c1", "c3")):
        ax.bar(x - 0.2, [s[name] for s in before], 0.4, color="tab:red", label="base spec")
        ax.bar(x + 0.2, [s[name] for s in after], 0.4, color="tab:blue", label="calibrated")
        ax.set_yscale("log")
        ax.set_xticks(x, [str(i) for i in x])
        ax.set_xlabel("segment")
        ax.set_title(f"RMS rig - twin, {name} ({units[name]})", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path


def figure_files(data: CalibrationData, before: Sequence[np.ndarray],
                 after: Sequence[np.ndarray], summary: dict, folder: Path) -> list[Path]:
    """Every figure of a calibration into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    return [rig_vs_twin(data, before, after, folder / "rig_vs_twin.png"),
            rig_vs_twin(data, before, after, folder / "rig_vs_twin_zoom.png", ZOOM_S),
            residual_bars(summary, folder / "residuals.png")]
