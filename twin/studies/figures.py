"""A study's figures (PNG), chosen by the study's shape.

* a grid over one parameter: each feature against it as a line, the nominal run marked, and,
  where physics gives one, the analytic reference -- a mode whose strain energy lies in the
  link whose flexural stiffness EJ is swept scales as sqrt(EJ) (Euler-Bernoulli), drawn
  through the nominal run;
* a grid over two parameters: a heat map of each feature, the nominal marked;
* a grid over more: each feature against each parameter (scatter);
* Monte Carlo draws: the histogram of each feature, the nominal marked, and each feature
  against each parameter (the sensitivities).

Only runs that completed are drawn; the figure's title says what was swept and how many runs
completed.  Axes are labelled in words with units (:func:`parameter_label`, :func:`label`),
not with the spec's keys.  Files are written whole and renamed into place
(:func:`twin.studies.store.atomic_write`).
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.figure import Figure

from twin.studies.plan import GridAxis, Study
from twin.studies.store import atomic_write
from twin.studies.summary import column, ok_rows
from twin.studies.task import FEATURES

N_COLUMNS = 4
NOMINAL = {"color": "tab:red", "lw": 1.0, "ls": "--"}
REFERENCE = {"color": "0.55", "lw": 4.0, "alpha": 0.45, "zorder": 1}
UNITS = {"_deg": "deg", "_pct": "%", "_s": "s", "_nm": "N m", "_hz": "Hz"}
# Units of the spec's keys, longest suffix first.
_KEY_UNITS = (("_nm_s_per_sector", "N m s/sector"), ("_nm_per_sector_s", "N m/(sector s)"),
              ("_nm_per_sector", "N m/sector"), ("_nm_s_per_rad", "N m s/rad"),
              ("_sectors_per_s", "sectors/s"), ("_rad_per_s", "rad/s"),
              ("_m_per_s2", "m/s\u00b2"), ("_1_per_s", "1/s"), ("_per_m", "1/m"),
              ("_kgm2", "kg m\u00b2"), ("_nm2", "N m\u00b2"), ("_nm", "N m"), ("_kg", "kg"),
              ("_hz", "Hz"), ("_deg", "deg"), ("_pct", "%"), ("_sectors", "sectors"),
              ("_s", "s"), ("_m", "m"), ("_n", "N"))
_KEY_WORDS = {"flexural_stiffness": "flexural stiffness EJ", "axial_stiffness":
              "axial stiffness EA", "mass_proportional": "mass-proportional damping \u03b2",
              "stiffness_proportional": "stiffness-proportional damping \u03b3",
              "mass_b": "bearing mass at B", "mass_c": "bearing mass at C",
              "inertia_a": "inertia at A", "inertia_d": "inertia at D",
              "coulomb_friction": "Coulomb friction", "viscous_friction": "viscous friction",
              **{k: k.capitalize() for k in ("kp", "kd", "ki", "kc1", "kc3", "tc")}}
_SECTIONS = ("links", "joints", "controller", "damping", "motor", "sensors", "gravity")
_FEATURE_WORDS = {"overshoot_deg": "overshoot", "overshoot_pct": "overshoot",
                  "settling_time_s": "settling time (\u00b15 %)",
                  "rise_time_s": "rise time (10-90 %)", "response_time_s": "response time (50 %)",
                  "peak_torque_nm": "peak torque", "c1_decay_s": "C1 decay time",
                  "c3_decay_s": "C3 decay time"}
_EJ_KEY = re.compile(r"^links\.(?P<link>crank|coupler|follower)\.flexural_stiffness_nm2$")


def label(name: str) -> str:
    """A feature in words with its unit: ``settling_time_s`` -> ``settling time (±5 %) (s)``."""
    for suffix, unit in UNITS.items():
        if name.endswith(suffix):
            words = _FEATURE_WORDS.get(name, name[: -len(suffix)].replace("_", " "))
            if name.startswith("mode_"):
                words = f"mode {name.split('_')[1]} frequency"
            return f"{words} ({unit})"
    return name.replace("_", " ")


def parameter_label(path: str) -> str:
    """A spec key in words with its unit:
    ``links.follower.flexural_stiffness_nm2`` -> ``follower flexural stiffness EJ (N m²)``."""
    *sections, key = path.split(".")
    unit = ""
    for suffix, name in _KEY_UNITS:
        if key.endswith(suffix):
            key, unit = key[: -len(suffix)], name
            break
    words = " ".join([s for s in sections if s not in _SECTIONS]
                     + [_KEY_WORDS.get(key, key.replace("_", " "))])
    return f"{words} ({unit})" if unit else words


def slug(path: str) -> str:
    """A file-name part for a dotted spec path."""
    return re.sub(r"[^A-Za-z0-9]+", "-", path).strip("-")


def _grid(n_panels: int) -> tuple[Figure, list]:
    n_rows = math.ceil(n_panels / N_COLUMNS)
    fig = Figure(figsize=(3.4 * N_COLUMNS, 2.8 * n_rows + 0.6), layout="constrained")
    axes = [fig.add_subplot(n_rows, N_COLUMNS, k + 1) for k in range(n_panels)]
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return atomic_write(path, buffer.getvalue())


def _completed(rows: pa.Table, table: pa.Table) -> str:
    return f"{rows.num_rows} of {table.num_rows} runs completed"


def _mode_link(rows: pa.Table, feature: str) -> str:
    """The link a mode's strain energy mostly lies in (the most frequent over the runs)."""
    if not feature.startswith("mode_") or f"{feature[:-3]}_link" not in rows.column_names:
        return ""
    links = [v for v in rows.column(f"{feature[:-3]}_link").to_pylist() if v]
    return max(set(links), key=links.count) if links else ""


def _nominal_value(nominal: Mapping[str, Any], name: str) -> float:
    value = nominal.get(name)
    return float(value) if isinstance(value, (int, float)) and value is not None else math.nan


def lines(table: pa.Table, axis: GridAxis, nominal: Mapping[str, Any], path: Path,
          name: str, features: Sequence[str] = FEATURES) -> Path:
    """A grid over one parameter: every feature against it, the nominal marked, sqrt(EJ)
    through the nominal for a mode of the link whose EJ is swept."""
    rows = ok_rows(table)
    x = column(rows, axis.path)
    order = np.argsort(x)
    fig, axes = _grid(len(features))
    ej = _EJ_KEY.match(axis.path)
    for ax, feature in zip(axes, features):
        y = column(rows, feature)
        ax.plot(x[order], y[order], "o-", ms=3.5, lw=1.2, color="tab:blue", label="runs")
        y0 = _nominal_value(nominal, feature)
        unit = parameter_label(axis.path).rpartition("(")[2].rstrip(")")
        ax.axvline(axis.base, **NOMINAL, label=f"nominal ({axis.base:g} {unit})")
        if math.isfinite(y0):
            ax.plot([axis.base], [y0], "D", color=NOMINAL["color"], ms=5)
        link = _mode_link(rows, feature)
        if ej and link == ej["link"] and math.isfinite(y0):
            grid = np.linspace(x.min(), x.max(), 50)
            ax.plot(grid, y0 * np.sqrt(grid / axis.base), **REFERENCE,
                    label="\u221aEJ through the nominal")
        title = label(feature) + (f", {link}" if link else "")
        ax.set_title(title, fontsize=8.5)
        ax.set_xlabel(parameter_label(axis.path), fontsize=7.5)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="best")
    fig.suptitle(f"{name}: {_what(features)} against the {parameter_label(axis.path)} "
                 f"({_completed(rows, table)})", fontsize=10)
    return _save(fig, path)


def heat_maps(table: pa.Table, axes_2d: Sequence[GridAxis], path: Path, name: str,
              features: Sequence[str] = FEATURES) -> Path:
    """A grid over two parameters: a heat map of every feature, the nominal marked."""
    rows = ok_rows(table)
    (ax_x, ax_y) = axes_2d
    xs, ys = np.array(sorted(ax_x.values)), np.array(sorted(ax_y.values))
    x, y = column(rows, ax_x.path), column(rows, ax_y.path)
    ix, iy = np.searchsorted(xs, x), np.searchsorted(ys, y)
    fig, panels = _grid(len(features))
    for ax, feature in zip(panels, features):
        z = np.full((ys.size, xs.size), np.nan)
        z[iy, ix] = column(rows, feature)
        mesh = ax.pcolormesh(xs, ys, z, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, shrink=0.9).ax.tick_params(labelsize=6.5)
        ax.plot([ax_x.base], [ax_y.base], "+", color="white", ms=10, mew=2)
        link = _mode_link(rows, feature)
        ax.set_title(label(feature) + (f", {link}" if link else ""), fontsize=8.5)
        ax.set_xlabel(parameter_label(ax_x.path), fontsize=7.5)
        ax.set_ylabel(parameter_label(ax_y.path), fontsize=7.5)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"{name}: {_what(features)} over the {parameter_label(ax_x.path)} and the "
                 f"{parameter_label(ax_y.path)} (+: nominal; {_completed(rows, table)})",
                 fontsize=10)
    return _save(fig, path)


def histograms(table: pa.Table, nominal: Mapping[str, Any], path: Path, name: str,
               features: Sequence[str] = FEATURES) -> Path:
    """Monte Carlo draws: one panel per feature, the histogram of its finite values, the
    nominal run's value marked."""
    rows = ok_rows(table)
    fig, axes = _grid(len(features))
    for ax, feature in zip(axes, features):
        v = column(rows, feature)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=min(30, max(5, int(math.sqrt(v.size)))), color="tab:blue",
                    alpha=0.8, label="draws")
        y0 = _nominal_value(nominal, feature)
        if math.isfinite(y0):
            ax.axvline(y0, **NOMINAL, label="nominal")
        ax.set_xlabel(label(feature), fontsize=8)
        ax.set_ylabel("runs", fontsize=7.5)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6.5, loc="best")
    fig.suptitle(f"{name}: spread of {_what(features)} over {table.num_rows} random draws "
                 f"({_completed(rows, table)})", fontsize=10)
    return _save(fig, path)


def scatters(table: pa.Table, parameters: Sequence[str], folder: Path, name: str,
             features: Sequence[str] = FEATURES) -> list[Path]:
    """One figure per parameter: every feature against it (the study's sensitivities)."""
    rows = ok_rows(table)
    paths = []
    for p in parameters:
        x = column(rows, p)
        fig, axes = _grid(len(features))
        for ax, feature in zip(axes, features):
            ax.plot(x, column(rows, feature), ".", ms=4, color="tab:blue")
            ax.set_xlabel(parameter_label(p), fontsize=7.5)
            ax.set_ylabel(label(feature), fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        fig.suptitle(f"{name}: {_what(features)} against the {parameter_label(p)} "
                     f"({_completed(rows, table)})", fontsize=10)
        paths.append(_save(fig, folder / f"scatter_{slug(p)}.png"))
    return paths


def measured(table: pa.Table, features: Sequence[str] = FEATURES) -> tuple[str, ...]:
    """The features some completed run measured (a modes-only study has no step features)."""
    rows = ok_rows(table)
    return tuple(f for f in features if np.isfinite(column(rows, f)).any())


def _what(features: Sequence[str]) -> str:
    step = any(not f.startswith("mode_") for f in features)
    modes = any(f.startswith("mode_") for f in features)
    return ("the step's features and the modes" if step and modes
            else "the step's features" if step else "the modes")


def study_figures(study: Study, table: pa.Table, nominal: Mapping[str, Any], folder: Path
                  ) -> list[Path]:
    """The figures that suit the study's shape (see the module docstring) into ``folder``, of
    the features its runs measured."""
    features = measured(table)
    if not features:
        return []
    grid = [p for p in study.parameters if isinstance(p, GridAxis)]
    if study.method == "grid" and len(grid) == 1:
        return [lines(table, grid[0], nominal, folder / f"against_{slug(grid[0].path)}.png",
                      study.name, features)]
    if study.method == "grid" and len(grid) == 2:
        return [heat_maps(table, grid, folder / "heat_maps.png", study.name, features)]
    if study.method == "grid":
        return scatters(table, study.parameter_paths, folder, study.name, features)
    return [histograms(table, nominal, folder / "histograms.png", study.name, features),
            *scatters(table, study.parameter_paths, folder, study.name, features)]
