"""Tables, figures and files of an ERLS-vs-Exudyn :class:`~validation.compare.Validation`.

``write_report(v, out)`` writes ``out/report.md`` (the tables with the figures embedded),
``out/modes.png``, ``out/open_loop.png``, ``out/mesh_convergence.png`` and
``out/validation.json``.  Figures are drawn on matplotlib ``Figure`` objects and saved with the
Agg canvas: no pyplot, no display, no global backend switch.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

from model_builder.kinematics import LINK_NAMES
from model_builder.engines import CRANK_CASES
from twin.loop.jsonio import dumps
from validation.campaign import Validation
from validation.engine_modes import N_MODES, max_mode_rel_diff, table2_rel_diff
from validation.engine_response import SIGNALS
from validation.paper import TABLE2_EXPERIMENTAL_HZ, TABLE2_NUMERICAL_HZ

FIGURES = ("modes.png", "open_loop.png", "mesh_convergence.png")
_MODE_COLOURS = ("tab:blue", "tab:orange", "tab:green")
_SIGNAL_LABELS = {"alpha": "crank angle alpha (deg)", "C1": "C1, crank (1/m)",
                  "C2": "C2, coupler (1/m)", "C3": "C3, follower (1/m)"}


def write_report(v: Validation, out: Path) -> list[Path]:
    """Write the report, figures and JSON into ``out`` (created); returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [plot_modes(v, out / FIGURES[0]), plot_open_loop(v, out / FIGURES[1]),
             plot_mesh_convergence(v, out / FIGURES[2])]
    md = out / "report.md"
    md.write_text(markdown(v), encoding="utf-8")
    js = out / "validation.json"
    js.write_text(dumps(v.as_json(), indent=1) + "\n", encoding="utf-8")
    return [md, js, *paths]


# --- tables -----------------------------------------------------------------------------------

def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _pct(x: float, digits: int = 2, sign: bool = True) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{100.0 * x:+.{digits}f} %" if sign else f"{100.0 * x:.{digits}f} %"


def modes_table(v: Validation) -> str:
    c = v.config
    paper, default = _m(c.erls_paper_mesh), _m(v.spec.erls_mesh)
    header = ["alpha (deg)", "crank", "mode", f"ERLS {paper} (paper) (Hz)",
              f"ERLS {default} (default) (Hz)", f"ERLS {_m(c.erls_mesh)} (Hz)",
              f"Exudyn {_m(c.exudyn_mesh)} (Hz)", f"ERLS {_fine(v)} vs Exudyn",
              f"ERLS {default} vs Exudyn", f"ERLS {paper} vs Exudyn"]
    rows = []
    for r in v.modes:
        fx = r.exudyn.frequencies_hz
        for k in range(N_MODES):
            rows.append([f"{r.alpha_deg:g}", r.crank, str(k + 1),
                         f"{r.erls_paper.frequencies_hz[k]:.3f}",
                         f"{r.erls_default.frequencies_hz[k]:.3f}",
                         f"{r.erls.frequencies_hz[k]:.3f}", f"{fx[k]:.3f}", _pct(r.rel_diff[k]),
                         _pct((r.erls_default.frequencies_hz[k] - fx[k]) / fx[k]),
                         _pct((r.erls_paper.frequencies_hz[k] - fx[k]) / fx[k])])
    return _table(header, rows)


def table2_table(v: Validation) -> str:
    header = ["alpha (deg)", "link", "Table 2 num. (Hz)", "Table 2 exp. (Hz)",
              f"ERLS {_m(v.config.erls_paper_mesh)} (paper)",
              f"ERLS {_m(v.spec.erls_mesh)} (default)", f"ERLS {_fine(v)}", "Exudyn"]
    rows = []
    for r in (r for r in v.modes if r.crank == "free"):
        engines = (r.erls_paper, r.erls_default, r.erls, r.exudyn)
        diffs = [table2_rel_diff(m) for m in engines]
        for name in TABLE2_NUMERICAL_HZ:
            cells = [f"{m.link_frequencies()[name]:.2f} ({_pct(d[name], 1)})"
                     for m, d in zip(engines, diffs)]
            rows.append([f"{r.alpha_deg:g}", name, f"{TABLE2_NUMERICAL_HZ[name]:.2f}",
                         f"{TABLE2_EXPERIMENTAL_HZ[name]:.2f}", *cells])
    return _table(header, rows)


def holding_table(v: Validation) -> str:
    header = ["alpha (deg)", "ERLS (N m)", "Exudyn (N m)", "kinetostatic (N m)",
              "Exudyn vs ERLS", "ERLS vs kinetostatic", "Exudyn vs kinetostatic",
              "kinetostatic at ERLS q = alpha - phi_A (N m)"]
    rows = [[f"{h.alpha_deg:g}", f"{h.erls_nm:.5f}", f"{h.exudyn_nm:.5f}",
             f"{h.kinetostatic_nm:.5f}", _pct((h.exudyn_nm - h.erls_nm) / h.erls_nm, 3),
             _pct((h.erls_nm - h.kinetostatic_nm) / h.kinetostatic_nm, 3),
             _pct((h.exudyn_nm - h.kinetostatic_nm) / h.kinetostatic_nm, 3),
             f"{h.erls_rigid_at_q_nm:.5f}"] for h in v.holding]
    return _table(header, rows)


def open_loop_table(v: Validation) -> str:
    c = v.config
    header = ["comparison", *SIGNALS]
    rows = [[f"ERLS {_m(c.erls_mesh)}, h = {c.erls_step_s * 1e3:g} ms vs Exudyn",
             *(_pct(x, 3, sign=False) for x in v.open_loop_nrmse.values())],
            [f"ERLS defaults {_m(v.spec.erls_mesh)} vs Exudyn",
             *(_pct(x, 3, sign=False) for x in v.default_open_loop_nrmse.values())],
            ["ERLS without beta vs ERLS with beta",
             *(_pct(x, 3, sign=False) for x in v.mass_damping.open_loop_nrmse.values())]]
    return _table(header, rows)


def runs_table(v: Validation) -> str:
    header = ["run", "mesh", "step (ms)", "wall time (s)", "wall s per simulated s",
              "integration steps"]
    c = v.config
    meta = {"erls": (c.erls_mesh, c.erls_step_s), "exudyn": (c.exudyn_mesh, c.exudyn_step_s),
            "erls defaults": (v.spec.erls_mesh, None)}
    rows = []
    for label, (mesh, step) in meta.items():
        t = v.runs[label]
        step_text = f"{step * 1e3:g}" if step else f"{1e3 * t.t_end_s / t.n_steps:g}"
        rows.append([label, _m(mesh), step_text, f"{t.wall_time_s:.3f}",
                     f"{t.wall_time_s / t.t_end_s:.3f}", str(t.n_steps)])
    return _table(header, rows)


def damping_table(v: Validation) -> str:
    d = v.mass_damping
    header = ["mode", "ERLS zeta (beta + gamma)", "ERLS zeta (gamma only)",
              "Exudyn zeta (material damping gamma)", "share of beta"]
    share = (d.zeta_erls - d.zeta_erls_no_beta) / d.zeta_erls
    rows = [[str(k + 1), f"{d.zeta_erls[k]:.5f}", f"{d.zeta_erls_no_beta[k]:.5f}",
             f"{d.zeta_exudyn[k]:.5f}", f"{share[k]:.1%}"] for k in range(len(d.zeta_erls))]
    return _table(header, rows)


def convergence_table(v: Validation) -> str:
    header = ["engine", "mesh", "elements", *(f"f{k + 1} (Hz)" for k in range(N_MODES)),
              "crank link (Hz)", "follower link (Hz)"]
    rows = [[p.engine, _m(p.mesh), str(sum(p.mesh)), *(f"{f:.3f}" for f in p.frequencies_hz),
             f"{p.links['crank']:.3f}", f"{p.links['follower']:.3f}"] for p in v.convergence]
    return _table(header, rows)


def _m(mesh: tuple[int, int, int]) -> str:
    return ",".join(str(n) for n in mesh)


def _fine(v: Validation) -> str:
    """What the comparison mesh is: converged (full run) or just finer (quick run)."""
    return "finer" if v.config.quick else "converged"


def verdict_table(v: Validation) -> str:
    rows = [[name, f"{c['value']:.4g}", f"{c['tolerance']:.4g}",
             "pass" if c["passed"] else "FAIL"] for name, c in v.verdict().items()]
    return _table(["check", "measured", "tolerance", "result"], rows)


def text_tables(v: Validation) -> str:
    """The tables printed by ``twin validate``."""
    parts = [("Verdict", verdict_table(v)),("Modes (first three elastic)", modes_table(v)),
             ("Table 2 (crank free)", table2_table(v)),
             ("Holding torques", holding_table(v)),
             ("Open loop NRMSE (RMS difference / range of the Exudyn signal)",
              open_loop_table(v)),
             ("Open-loop runs", runs_table(v)),
             ("Mass-proportional damping (alpha = 0, crank free)", damping_table(v)),
             ("Mesh convergence (alpha = 0, crank free)", convergence_table(v))]
    return "\n\n".join(f"{title}\n{table}" for title, table in parts)


def markdown(v: Validation) -> str:
    c = v.config
    kind = "quick (coarse meshes)" if c.quick else "full"
    ol = c.open_loop
    return "\n\n".join([
        "# ERLS vs Exudyn cross-validation",
        f"Spec `{v.spec.source}`; {kind} run, {v.wall_time_s:.1f} s. ERLS paper mesh "
        f"{_m(c.erls_paper_mesh)}, {_fine(v)} ERLS mesh {_m(c.erls_mesh)}, Exudyn mesh "
        f"{_m(c.exudyn_mesh)} ({c.label}). Largest relative difference of the first three "
        f"modes (ERLS {_m(c.erls_mesh)} vs Exudyn): "
        f"**{_pct(max_mode_rel_diff(v.modes), 3, sign=False)}**.",
        "## Verdict", verdict_table(v),
        "## Modes", modes_table(v), "![modes](modes.png)",
        "## Table 2 of the paper (link frequencies, crank free)",
        "The paper's values are means over the motion; a linearised mode at one pose matches "
        "them only to about a percent.", table2_table(v),
        "## Static holding torques",
        "The ERLS torque is exactly the kinetostatic torque at the ERLS angle q = alpha - phi_A "
        "(phi_A: elastic rotation of the crank at A); Exudyn, with no rigid reference system, "
        "agrees with it: the difference from the kinetostatic torque at alpha is the crank's "
        "elastic rotation times the gravity stiffness d tau_g / d alpha.", holding_table(v),
        "## Open loop",
        f"Static equilibrium at alpha = {math.degrees(ol.alpha0_rad):g} deg, holding torque "
        f"+ {ol.step.torque_nm:g} N m from t = {ol.step.step_time_s:g} s, {ol.duration_s:g} s "
        f"of {v.configuration.sampling_time_s * 1e3:g} ms ticks through the Plant protocol.",
        open_loop_table(v),
        runs_table(v), "![open loop](open_loop.png)",
        "## Mass-proportional damping",
        "Exudyn's cable elements damp strain rates only (the gamma term); the beta term of "
        "eq. (21) acts on elastic velocities and is measured here on the ERLS model.",
        damping_table(v),
        "## Mesh convergence", convergence_table(v), "![mesh convergence](mesh_convergence.png)",
    ]) + "\n"


# --- figures ----------------------------------------------------------------------------------

def _mesh_labels(v: Validation) -> dict[str, str]:
    """What each ERLS mesh of the figures is."""
    c = v.config
    return {"exudyn": f"Exudyn {_m(c.exudyn_mesh)} (ANCF)",
            "erls": f"ERLS {_m(c.erls_mesh)} ({_fine(v)})",
            "erls_default": f"ERLS {_m(v.spec.erls_mesh)} (the spec's default, the twin's)",
            "erls_paper": f"ERLS {_m(c.erls_paper_mesh)} (the paper's {sum(c.erls_paper_mesh)} "
                          f"elements)"}


_MESH_STYLES = {"exudyn": {"color": "black", "marker": "x", "ls": "-"},
                "erls": {"color": "tab:red", "marker": "o", "ls": "--", "mfc": "none"},
                "erls_default": {"color": "tab:purple", "marker": "D", "ls": "-.", "mfc": "none",
                                 "ms": 5},
                "erls_paper": {"color": "tab:blue", "marker": "s", "ls": ":", "mfc": "none"}}


def plot_modes(v: Validation, path: Path) -> Path:
    """Each of the first three modes against alpha, both crank cases, every mesh, with Table 2;
    and the relative differences from Exudyn.  The legends sit outside the axes, so no point
    hides under one."""
    fig = Figure(figsize=(13, 14), layout="constrained")
    axes = fig.subplots(N_MODES + 1, 2, sharex=True)
    labels = _mesh_labels(v)
    table2 = {0: "follower", 2: "crank"}
    for col, crank in enumerate(CRANK_CASES):
        rows = [r for r in v.modes if r.crank == crank]
        alpha = [r.alpha_deg for r in rows]
        dax = axes[N_MODES, col]
        for k in range(N_MODES):
            ax = axes[k, col]
            fx = np.array([r.exudyn.frequencies_hz[k] for r in rows])
            for key in ("exudyn", "erls", "erls_default", "erls_paper"):
                f = np.array([getattr(r, key).frequencies_hz[k] for r in rows])
                ax.plot(alpha, f, label=labels[key], **_MESH_STYLES[key])
                if key != "exudyn":
                    dax.plot(alpha, 100 * (f - fx) / fx, color=_MODE_COLOURS[k],
                             marker=_MESH_STYLES[key]["marker"], mfc="none",
                             ls=_MESH_STYLES[key]["ls"],
                             label=f"mode {k + 1}, {labels[key].split(' (')[0]}")
            if crank == "free" and k in table2:
                name = table2[k]
                ax.axhline(TABLE2_NUMERICAL_HZ[name], color="grey", lw=1.0,
                           label=f"Table 2 {name}, numerical")
                ax.axhline(TABLE2_EXPERIMENTAL_HZ[name], color="grey", lw=1.0, ls="--",
                           label=f"Table 2 {name}, experimental")
            link = LINK_NAMES[int(np.argmax(rows[0].exudyn.link_shares[k]))]
            ax.set_title(f"mode {k + 1} ({link}-dominated), crank {crank}", fontsize=10)
            ax.set_ylabel("frequency (Hz)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                      borderaxespad=0.0, frameon=False)
        dax.axhspan(-1.0, 1.0, color="green", alpha=0.07, label="\u00b11 % (acceptance)")
        dax.axhline(0.0, color="black", lw=0.6)
        dax.set_title(f"ERLS relative to Exudyn, crank {crank}", fontsize=10)
        dax.set_xlabel("crank angle alpha (deg)")
        dax.set_ylabel("(f ERLS - f Exudyn) / f Exudyn (%)")
        dax.grid(alpha=0.3)
        dax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                   borderaxespad=0.0, frameon=False)
    fig.suptitle("First three elastic modes about the static equilibrium: ERLS vs Exudyn")
    fig.savefig(path, dpi=100)
    return path


def plot_open_loop(v: Validation, path: Path) -> Path:
    """alpha, C1, C2, C3 of both engines overlaid, with the NRMSE of each signal."""
    fig = Figure(figsize=(11, 11))
    axes = fig.subplots(4, 1, sharex=True)
    err = v.open_loop_nrmse
    c = v.config
    for j, (ax, name) in enumerate(zip(axes, SIGNALS)):
        scale = math.degrees(1.0) if name == "alpha" else 1.0
        for trace, style, label in (
                (v.runs["exudyn"], dict(color="black", lw=1.4),
                 f"Exudyn {_m(c.exudyn_mesh)}, h = {c.exudyn_step_s * 1e3:g} ms"),
                (v.runs["erls"], dict(color="tab:red", lw=1.0, ls="--"),
                 f"ERLS {_m(c.erls_mesh)}, h = {c.erls_step_s * 1e3:g} ms"),
                (v.runs["erls defaults"], dict(color="tab:blue", lw=0.8, ls=":"),
                 f"ERLS defaults {_m(v.spec.erls_mesh)}")):
            ax.plot(trace.t_s, scale * trace.signals[:, j], label=label, **style)
        ax.axvline(c.open_loop.step.step_time_s, color="grey", lw=0.7, ls="-.",
                   label=f"+{c.open_loop.step.torque_nm:g} N m torque step")
        ax.set_ylabel(_SIGNAL_LABELS[name])
        ax.set_title(f"{name}: NRMSE ERLS vs Exudyn = {100 * err[name]:.3f} % "
                     f"(ERLS defaults: {100 * v.default_open_loop_nrmse[name]:.3f} %)",
                     fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle("Open loop from static equilibrium at alpha = 0: holding torque + step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_mesh_convergence(v: Validation, path: Path) -> Path:
    """First three frequencies of both engines against the number of elements (log axis,
    ticked at the meshes themselves), Table 2 where it applies; one legend under the panels."""
    fig = Figure(figsize=(14, 5.2), layout="constrained")
    axes = fig.subplots(1, N_MODES)
    table2 = {0: "follower", 2: "crank"}
    meshes = v.config.convergence_meshes
    counts = [sum(m) for m in meshes]
    for k, ax in enumerate(axes):
        for engine, style in (("erls", _MESH_STYLES["erls"]),
                              ("exudyn", _MESH_STYLES["exudyn"])):
            pts = [p for p in v.convergence if p.engine == engine]
            ax.plot([sum(p.mesh) for p in pts], [p.frequencies_hz[k] for p in pts],
                    label="ERLS" if engine == "erls" else "Exudyn (ANCF)", **style)
        if k in table2:
            name = table2[k]
            ax.axhline(TABLE2_NUMERICAL_HZ[name], color="grey", lw=0.8,
                       label=f"Table 2, numerical ({TABLE2_NUMERICAL_HZ[name]} Hz)")
            ax.axhline(TABLE2_EXPERIMENTAL_HZ[name], color="grey", lw=0.8, ls="--",
                       label=f"Table 2, experimental ({TABLE2_EXPERIMENTAL_HZ[name]} Hz)")
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(FixedLocator(counts))
        ax.xaxis.set_major_formatter(FixedFormatter(
            [f"{n}\n({_m(m)})" for n, m in zip(counts, meshes)]))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.tick_params(axis="x", labelsize=7.5)
        ax.set_xlabel("elements in the linkage (crank, coupler, follower)")
        ax.set_ylabel(f"mode {k + 1} frequency (Hz)")
        finest = [p for p in v.convergence if p.engine == "exudyn"][-1]
        link = min(finest.links, key=lambda n: abs(finest.links[n] - finest.frequencies_hz[k]))
        ax.set_title(f"mode {k + 1} ({link}), alpha = 0, crank free")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=2,
                  frameon=False)
    fig.suptitle("Mesh convergence of both engines", fontsize=10)
    fig.savefig(path, dpi=110)
    return path
