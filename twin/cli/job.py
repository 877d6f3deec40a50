"""``twin job``: the main job of ``make run`` -- the most complete thing the twin does today.

1. The ERLS model's modes at the rest position (crank free and locked) against Table 2.
2. An open loop: 1.5 s of rocking under the holding torque + 0.2 N m at 2 Hz, the elastic
   frequencies measured from the response (they must agree with the modes).
3. The paper's step experiment with and without vibration control against Table 4 (Figs. 5-8).
4. The twin in lockstep with the built-in rig emulator (a separate process on loopback) for a
   few seconds of the back-and-forth reference: no divergence on the default rig profile.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from twin.cli.checks import load_checked
from twin.cli.common import (Console, HelpFormatter, add_common, exit_code, output_dir,
                             stop_on_sigint)
from twin.cli.run import Session, lockstep_session
from twin.cli.run import format_summary as format_lockstep
from twin.cli.step import step_summary
from twin.loop.outputs import CsvStream, OutputDir, write_dict_rows
from validation.paper import (TABLE2_NUMERICAL_HZ, TABLE4_EXPERIMENTAL, TABLE4_NUMERICAL,
                              table4_verdict)

OPEN_LOOP_S = 1.5
LOCKSTEP_S = 6.0
# The linearised modes at one pose against Table 2's means over the motion (DESIGN.md: "only to
# about a percent"), and the response frequencies against the modes: the generalized-alpha
# period error (omega h)^2 / 12 at the plant's 0.5 ms step is 0.47 % on the crank mode (76 Hz;
# twin bench measures 0.48 %), 0.10 % on the follower's, plus a spectral resolution of ~0.1 %.
TABLE2_TOLERANCE = 1.5e-2
RESPONSE_TOLERANCE = 7e-3


def add_parser(sub) -> None:
    p = sub.add_parser(
        "job", formatter_class=HelpFormatter,
        help="the main job of `make run`: modes, open loop, the paper's step experiment",
        description=__doc__.split("\n", 1)[1].strip() + "\n\nWrites DIR/summary.json (every "
        "figure and the verdict), DIR/open_loop.csv, DIR/step/ (CSVs and Figs. 5-8) and "
        "DIR/lockstep/ (run.mcap, frames.csv, events.json of the lockstep run). Exit status 1 "
        "when a check fails.")
    add_common(p, model=False, out="output directory")
    p.set_defaults(func=run, out=Path("runs/latest"))


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    configuration = load_checked(args, console)
    out = output_dir(args.out, console)
    try:
        with stop_on_sigint() as stop:
            summary = _stages(configuration, out, console, stop)
    except BaseException:
        if not out.finished:
            out.discard()
        raise
    summary["out"] = str(out.finish(summary))
    if summary["status"] != "completed":
        console.warn(f"the job {summary['status']}; kept what it computed in {summary['out']}")
    if args.json:
        console.emit_json(summary)
    else:
        print(format_summary(summary))
    return exit_code(summary["status"], summary.get("passed", False))


def _stages(configuration, out: OutputDir, console: Console, stop) -> dict:
    from model_builder.erls import build_erls, ErlsPlant, modes
    from twin.loop.experiments import (OPEN_LOOP_COLUMNS, open_loop, RockingTorque, run_step,
                                       warm_up)
    from twin.loop.metrics import step_run_features
    from validation.spectra import response_frequencies
    from validation.step_figures import step_figures
    spec = configuration.linkage
    summary = {"status": "completed", "spec": spec.source, "erls_mesh": list(spec.erls_mesh)}
    summary["compile_time_s"] = warm_up(configuration)
    checks: dict[str, bool] = {}
    summary["checks"], summary["passed"] = checks, False      # the checks made so far

    console.note("[1/4] modes of the ERLS model at alpha = 0")
    model = build_erls(spec)
    free, locked = modes(model, 0.0, "free"), modes(model, 0.0, "locked")
    links = free.link_frequencies()
    table2 = {name: links[name] / ref - 1.0 for name, ref in TABLE2_NUMERICAL_HZ.items()}
    checks["modes_vs_table2"] = all(abs(d) <= TABLE2_TOLERANCE for d in table2.values())
    summary["modes"] = {"free": free.as_json(6), "locked": locked.as_json(6),
                        "table2_numerical_hz": TABLE2_NUMERICAL_HZ, "table2_rel_diff": table2}

    console.note(f"[2/4] open loop: holding torque + 0.2 N m at 2 Hz for {OPEN_LOOP_S:g} s")
    rocking = RockingTorque(0.2, 2.0, free.rigid_rate_1_per_s)
    with CsvStream(out.path / "open_loop.csv", OPEN_LOOP_COLUMNS) as csv_stream:
        ol = open_loop(ErlsPlant(spec), rocking, OPEN_LOOP_S, configuration.sampling_time_s,
                       sink=csv_stream.write, stop=stop)
    summary["open_loop"] = {"status": ol.status, "message": ol.message,
                            "alpha_range_deg": [math.degrees(ol.signals[:, 0].min()),
                                                math.degrees(ol.signals[:, 0].max())]}
    if ol.status != "completed":
        summary["status"] = ol.status
        return summary
    measured = response_frequencies(ol.t_s, ol.signals[:, 1:4], free)
    summary["open_loop"]["response_frequencies_hz"] = measured
    checks["response_frequencies_vs_modes"] = all(
        abs(f / links[name] - 1.0) <= RESPONSE_TOLERANCE for name, f in measured.items())

    console.note("[3/4] step experiment (+45 deg at 0.1 s), with and without vibration control")
    runs = [run_step(configuration, vibration_control=v, stop=stop) for v in (True, False)]
    step_dir = out.path / "step"
    step_dir.mkdir()
    for r in runs:
        write_dict_rows(step_dir / f"step_{'with' if r.vibration_control else 'without'}"
                                   f"_vibration_control.csv", [rec.as_row() for rec in r.records])
    summary["step"] = {"with_vibration_control": step_summary(runs[0]),
                       "without_vibration_control": step_summary(runs[1]),
                       "table4_numerical": vars(TABLE4_NUMERICAL),
                       "table4_experimental": vars(TABLE4_EXPERIMENTAL)}
    if any(r.status != "completed" for r in runs):
        summary["status"] = next(r.status for r in runs if r.status != "completed")
        return summary
    step_figures(runs, step_dir)
    verdict = table4_verdict(step_run_features(runs[0]))
    summary["step"]["table4_verdict"] = verdict
    checks["step_vs_table4"] = all(c["passed"] for c in verdict.values())

    console.note(f"[4/4] the twin in lockstep with the rig emulator for {LOCKSTEP_S:g} s")
    lock_dir = out.path / "lockstep"
    lock_dir.mkdir()
    lockstep = lockstep_session(configuration, Session(duration_s=LOCKSTEP_S), console, stop,
                                lock_dir)
    summary["lockstep"] = lockstep
    if lockstep["status"] != "completed":
        summary["status"] = lockstep["status"]
        return summary
    checks["lockstep_no_divergence"] = not lockstep["divergence_events"]
    checks["lockstep_log_complete"] = lockstep["log"]["complete"]
    summary["passed"] = all(checks.values())
    return summary


def format_summary(summary: dict) -> str:
    """The human report of the main job."""
    lines = []
    m = summary["modes"]
    lines.append(f"ERLS modes at alpha = 0 (mesh {','.join(map(str, summary['erls_mesh']))})")
    lines.append(f"  crank free:   {', '.join(f'{f:.2f}' for f in m['free']['frequencies_hz'][:4])}"
                 f" Hz;  rigid saddle +/-{m['free']['rigid_rate_1_per_s']:.3f} 1/s")
    lines.append(f"  crank locked: "
                 f"{', '.join(f'{f:.2f}' for f in m['locked']['frequencies_hz'][:4])} Hz")
    for link in ("crank", "follower"):
        f, ref = m["free"]["links"][link], m["table2_numerical_hz"][link]
        lines.append(f"  {link:<8} {f:7.2f} Hz   Table 2: {ref:.2f} Hz ({(f / ref - 1):+.2%})")
    ol = summary["open_loop"]
    if "response_frequencies_hz" in ol:
        lines.append("Open loop, 1.5 s rocking: alpha in "
                     f"[{ol['alpha_range_deg'][0]:.2f}, {ol['alpha_range_deg'][1]:.2f}] deg; "
                     "frequencies measured from the response: "
                     + ", ".join(f"{k} {v:.2f} Hz"
                                 for k, v in ol["response_frequencies_hz"].items()))
    if "step" in summary:
        st = summary["step"]
        num, exp = st["table4_numerical"], st["table4_experimental"]
        lines.append(f"Step +45 deg at 0.1 s (times from the step)"
                     f"{'with VC':>12}{'without':>10}{'T4 num':>9}{'T4 exp':>9}")
        for key, name in (("overshoot_pct", "overshoot (%)"), ("settling_time_s", "settling (s)"),
                          ("rise_time_s", "rise 10-90 % (s)"),
                          ("response_time_s", "response (s)")):
            lines.append(f"  {name:<41}{st['with_vibration_control'].get(key, math.nan):>12.3f}"
                         f"{st['without_vibration_control'].get(key, math.nan):>10.3f}"
                         f"{num[key]:>9.3f}{exp[key]:>9.3f}")
        peak = "peak torque (N m)"
        lines.append(f"  {peak:<41}"
                     f"{st['with_vibration_control'].get('peak_torque_nm', math.nan):>12.3f}"
                     f"{st['without_vibration_control'].get('peak_torque_nm', math.nan):>10.3f}")
    if "lockstep" in summary:
        lines.append(format_lockstep(summary["lockstep"]))
    if "checks" in summary:
        lines.append("Verdict: " + ", ".join(f"{k} {'pass' if v else 'FAIL'}"
                                             for k, v in summary["checks"].items()))
    lines.append(f"status {summary['status']}; files in {summary.get('out', '?')}")
    return "\n".join(lines)
