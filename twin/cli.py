"""The ``twin`` command line.

Every command takes ``--spec FILE.toml`` (default: the prototype); ``--json`` prints exactly one
JSON object on stdout and nothing else; progress and human tables go to stderr / stdout
respectively; ``--out DIR`` receives files.  Errors the twin raises on purpose
(:class:`~model_builder.errors.TwinError`) end the command with one clear line and exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from model_builder.engines import ENGINES, compute_modes, make_plant
from model_builder.errors import SpecError, TwinError
from model_builder.modal import CRANK_CASES
from model_builder.spec import LinkageSpec, load_spec
from validation.jsonio import dumps

TICK_S = 2e-3


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except TwinError as exc:
        print(f"twin {args.command}: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twin", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_modes(sub)
    _add_simulate(sub)
    _add_step(sub)
    _add_validate(sub)
    return parser


# --- shared options ---------------------------------------------------------------------------

def _common(p: argparse.ArgumentParser, *, model: bool = True, out: bool = True) -> None:
    p.add_argument("--spec", type=Path, default=None, help="linkage spec TOML (default: prototype)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    if out:
        p.add_argument("--out", type=Path, default=None, help="directory for output files")
    if model:
        p.add_argument("--model", choices=ENGINES, default="erls", help="engine (default erls)")
        p.add_argument("--mesh", type=_mesh, default=None,
                       help="elements on crank,coupler,follower, e.g. 1,2,2")


def _mesh(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(p) for p in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 1:
        raise argparse.ArgumentTypeError(f"expected three element counts >= 1 like 2,3,3, "
                                         f"got {text!r}")
    return parts


def _load(args: argparse.Namespace) -> LinkageSpec:
    return load_spec(args.spec)


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _emit_json(obj: dict) -> None:
    """One strict JSON object on stdout (NaN and infinities become null)."""
    sys.stdout.write(dumps(obj) + "\n")


# --- twin run ---------------------------------------------------------------------------------

def _add_run(sub) -> None:
    p = sub.add_parser("run", help="the main job: modes, open loop, the paper's step experiment")
    _common(p, model=False)
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from validation.main_job import format_summary, run_main_job

    out = args.out or Path("runs/latest")
    summary = run_main_job(_load(args), out, _progress)
    _progress(f"wrote {out}/summary.json, {out}/open_loop.csv, {out}/step/")
    if args.json:
        _emit_json(summary)
    else:
        print(format_summary(summary))
    return 0


# --- twin modes -------------------------------------------------------------------------------

def _add_modes(sub) -> None:
    p = sub.add_parser("modes", help="linearised natural frequencies about a static equilibrium")
    _common(p, out=False)
    p.add_argument("--alpha", type=float, default=0.0, help="measured crank angle, deg")
    p.add_argument("--crank", choices=CRANK_CASES, default="free",
                   help="free: torque held (controlled case); locked: crank angle held")
    p.add_argument("--count", type=int, default=6, help="how many frequencies to list")
    p.set_defaults(func=_cmd_modes)


def _cmd_modes(args: argparse.Namespace) -> int:
    spec = _load(args)
    result = compute_modes(args.model, spec, math.radians(args.alpha), args.crank, args.mesh)
    report = result.as_json(args.count)
    if args.json:
        _emit_json(report)
        return 0
    mesh = args.mesh or (spec.erls_mesh if args.model == "erls" else spec.exudyn_mesh)
    print(f"{args.model} modes at alpha = {args.alpha:g} deg, crank {args.crank}, "
          f"mesh {','.join(map(str, mesh))}")
    print(f"{'mode':>4}  {'f (Hz)':>10}  {'crank':>6} {'coupler':>7} {'follower':>8}")
    for k, f in enumerate(report["frequencies_hz"]):
        shares = result.link_shares[k]
        print(f"{k + 1:>4}  {f:>10.3f}  {shares[0]:>6.1%} {shares[1]:>7.1%} {shares[2]:>8.1%}")
    for name, f in report["links"].items():
        print(f"lowest {name}-dominated mode: {f:.3f} Hz")
    if not math.isnan(result.rigid_rate_1_per_s):
        print(f"rigid saddle mode: +/-{result.rigid_rate_1_per_s:.3f} 1/s")
    return 0


# --- twin simulate ----------------------------------------------------------------------------

def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="open loop from static equilibrium")
    _common(p)
    p.add_argument("--alpha0", type=float, default=0.0, help="initial crank angle, deg")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--torque", type=float, default=0.0,
                   help="extra constant torque on top of the holding torque, N m")
    g.add_argument("--torque-file", type=Path, default=None,
                   help="CSV with columns t,torque (s, N m) added to the holding torque")
    p.add_argument("--duration", type=float, default=0.5, help="simulated time, s")
    p.set_defaults(func=_cmd_simulate)


def _read_torque_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t, torque) columns of a CSV with a header naming ``t`` and ``torque``."""
    field = f"--torque-file {path}"
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise SpecError(field, f"cannot read ({exc.strerror})") from None
    if not rows or not {"t", "torque"} <= set(rows[0]):
        raise SpecError(field, "expected a header with columns 't' and 'torque'")
    try:
        t = np.array([float(r["t"]) for r in rows])
        tau = np.array([float(r["torque"]) for r in rows])
    except (TypeError, ValueError):
        raise SpecError(field, "expected numbers in columns 't' and 'torque'") from None
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(tau)):
        raise SpecError(field, "expected strictly increasing t and finite torques")
    return t, tau


def _cmd_simulate(args: argparse.Namespace) -> int:
    spec = _load(args)
    plant = make_plant(args.model, spec, args.mesh)
    m = plant.reset(math.radians(args.alpha0))
    hold = plant.holding_torque_nm
    if args.torque_file is not None:
        t_tab, tau_tab = _read_torque_file(args.torque_file)
    else:
        t_tab, tau_tab = np.zeros(1), np.array([args.torque])
    n_ticks = max(1, round(args.duration / TICK_S))
    _progress(f"{args.model}: holding torque {hold:.5f} N m at alpha0 = {args.alpha0:g} deg; "
              f"{n_ticks} ticks of {TICK_S * 1e3:g} ms")
    rows = [(m.t_s, m.alpha_rad, *m.curvatures_per_m)]
    t0 = time.perf_counter()
    for k in range(n_ticks):
        m = plant.advance(hold + float(np.interp(k * TICK_S, t_tab, tau_tab)), TICK_S)
        rows.append((m.t_s, m.alpha_rad, *m.curvatures_per_m))
    wall = time.perf_counter() - t0
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "simulate.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m"])
            w.writerows(rows)
        _progress(f"wrote {path}")
    report = {"t_end": m.t_s, "alpha_end_rad": m.alpha_rad, "wall_time_s": wall,
              "steps": int(getattr(plant, "n_steps", n_ticks))}
    if args.json:
        _emit_json(report)
    else:
        print(f"t_end {m.t_s:.4f} s  alpha_end {math.degrees(m.alpha_rad):.4f} deg  "
              f"wall {wall:.3f} s ({m.t_s / wall:.1f}x real time)  steps {report['steps']}")
    return 0


# --- twin step --------------------------------------------------------------------------------

def _add_step(sub) -> None:
    p = sub.add_parser("step", help="the paper's closed-loop step experiment (Table 4, Figs. 5-8)")
    _common(p)
    p.add_argument("--no-vibration-control", action="store_true",
                   help="Kc1 = Kc3 = 0 (the paper's comparison case)")
    p.add_argument("--controller", type=Path, default=None,
                   help="TOML with a [controller] table (default: the spec's, else the "
                        "prototype's)")
    p.set_defaults(func=_cmd_step)


def _cmd_step(args: argparse.Namespace) -> int:
    from controller.config import load_controller_config
    from hil.signals import load_signal_config
    from validation.paper import TABLE4_EXPERIMENTAL, TABLE4_NUMERICAL
    from validation.step import run_step, write_csv
    from validation.step_figures import step_figures

    spec = _load(args)
    gains = load_controller_config(args.controller or args.spec, fallback=args.controller is None)
    signals = load_signal_config(args.spec, fallback=True)
    vib = not args.no_vibration_control
    _progress(f"{args.model}: +45 deg step at 0.1 s, {'with' if vib else 'without'} vibration "
              f"control (gains from {gains.source})")
    run = run_step(spec, gains, signals, engine=args.model, mesh=args.mesh,
                   vibration_control=vib)
    if args.out is not None:
        _progress(f"{args.model}: the {'without' if vib else 'with'} case for the overlays")
        other = run_step(spec, gains, signals, engine=args.model, mesh=args.mesh,
                         vibration_control=not vib)
        args.out.mkdir(parents=True, exist_ok=True)
        for r in (run, other):
            name = "with" if r.vibration_control else "without"
            _progress(f"wrote {write_csv(r, args.out / f'step_{name}_vibration_control.csv')}")
        for path in step_figures([run, other] if vib else [other, run], args.out):
            _progress(f"wrote {path}")
    if args.json:
        _emit_json(run.summary())
        return 0
    f, num, exp = run.features, TABLE4_NUMERICAL, TABLE4_EXPERIMENTAL
    rows = [("overshoot (deg)", f.overshoot_deg, num.overshoot_deg, exp.overshoot_deg),
            ("overshoot (%)", f.overshoot_pct, num.overshoot_pct, exp.overshoot_pct),
            ("settling +-5 % (s)", f.settling_time_s, num.settling_time_s, exp.settling_time_s),
            ("rise 10-90 % (s)", f.rise_time_s, num.rise_time_s, exp.rise_time_s),
            ("response 50 % (s)", f.response_time_s, num.response_time_s, exp.response_time_s),
            ("peak torque (N m)", f.peak_torque_nm, math.nan, math.nan),
            ("C1 decay to 10 % (s)", f.c1_decay_s, math.nan, math.nan),
            ("C3 decay to 10 % (s)", f.c3_decay_s, math.nan, math.nan)]
    print(f"step response, {run.engine}, {'with' if vib else 'without'} vibration control "
          f"(times from the step at 0.1 s)")
    print(f"{'feature':<22}{'this run':>10}{'Table 4 num':>13}{'Table 4 exp':>13}")
    for name, value, paper_num, paper_exp in rows:
        print(f"{name:<22}{value:>10.4g}" + "".join(
            f"{v:>13.4g}" if math.isfinite(v) else f"{'-':>13}" for v in (paper_num, paper_exp)))
    print(f"wall time {run.wall_time_s:.3f} s for 1.5 s simulated")
    return 0


# --- twin validate ----------------------------------------------------------------------------

def _add_validate(sub) -> None:
    p = sub.add_parser("validate", help="ERLS vs Exudyn: modes, Table 2, open loop, convergence")
    _common(p, model=False)
    p.add_argument("--quick", action="store_true",
                   help="coarse meshes and steps (seconds; for the test suite)")
    p.set_defaults(func=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    from validation.compare import validate
    from validation.report import text_tables, write_report

    v = validate(_load(args), quick=args.quick, progress=_progress)
    if args.out is not None:
        for path in write_report(v, args.out):
            _progress(f"wrote {path}")
    if args.json:
        _emit_json(v.summary_json())
    else:
        print(text_tables(v))
    return 0
