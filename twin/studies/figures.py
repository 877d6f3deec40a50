"""A study's figures (PNG): a histogram of each feature, and each feature against each parameter.

Only runs that completed are drawn (the titles say how many of how many).  Files are written
whole and renamed into place (:func:`twin.studies.store.atomic_write`).
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
from matplotlib.figure import Figure

from twin.studies.store import atomic_write
from twin.studies.summary import column, ok_rows
from twin.studies.task import FEATURES

N_COLUMNS = 4
UNITS = {"_deg": "deg", "_pct": "%", "_s": "s", "_nm": "N m", "_hz": "Hz"}


def label(name: str) -> str:
    """``settling_time_s`` -> ``settling time (s)``."""
    for suffix, unit in UNITS.items():
        if name.endswith(suffix):
            return f"{name[: -len(suffix)].replace('_', ' ')} ({unit})"
    return name.replace("_", " ")


def slug(path: str) -> str:
    """A file-name part for a dotted spec path."""
    return re.sub(r"[^A-Za-z0-9]+", "-", path).strip("-")


def _grid(n_panels: int) -> tuple[Figure, list]:
    n_rows = math.ceil(n_panels / N_COLUMNS)
    fig = Figure(figsize=(3.2 * N_COLUMNS, 2.6 * n_rows), layout="constrained")
    axes = [fig.add_subplot(n_rows, N_COLUMNS, k + 1) for k in range(n_panels)]
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return atomic_write(path, buffer.getvalue())


def histograms(table: pa.Table, path: Path, title: str,
               features: Sequence[str] = FEATURES) -> Path:
    """One panel per feature: the histogram of its finite values over the completed runs."""
    rows = ok_rows(table)
    fig, axes = _grid(len(features))
    for ax, name in zip(axes, features):
        v = column(rows, name)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=min(30, max(5, int(math.sqrt(v.size)))), color="tab:blue",
                    alpha=0.8)
        ax.set_xlabel(label(name), fontsize=8)
        ax.set_title(f"{v.size} of {table.num_rows} runs", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def scatters(table: pa.Table, parameters: Sequence[str], folder: Path, title: str,
             features: Sequence[str] = FEATURES) -> list[Path]:
    """One figure per parameter: every feature against it (the study's sensitivities)."""
    rows = ok_rows(table)
    paths = []
    for p in parameters:
        x = column(rows, p)
        fig, axes = _grid(len(features))
        for ax, name in zip(axes, features):
            y = column(rows, name)
            ax.plot(x, y, ".", ms=4, color="tab:blue")
            ax.set_xlabel(p, fontsize=7)
            ax.set_ylabel(label(name), fontsize=8)
            ax.tick_params(labelsize=7)
        fig.suptitle(f"{title}: features against {p} ({rows.num_rows} of {table.num_rows} "
                     f"runs completed)", fontsize=10)
        paths.append(_save(fig, folder / f"scatter_{slug(p)}.png"))
    return paths
