"""``twin validate``: ERLS against Exudyn and the paper (modes, Table 2, open loop, meshes)."""

from __future__ import annotations

import argparse

from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OK, Console,
                             HelpFormatter, add_common, load, output_dir, stop_on_sigint)
from validation.paper import ALPHA_NRMSE_TOLERANCE, GAUGE_NRMSE_TOLERANCE, MODE_TOLERANCE


def add_parser(sub) -> None:
    p = sub.add_parser(
        "validate", formatter_class=HelpFormatter,
        help="ERLS vs Exudyn vs the paper: modes, Table 2, open loop, mesh convergence",
        description="Cross-validation of the ERLS model against the Exudyn model of the same "
                    "spec: modes at 0/22.5/45 deg (crank free and locked) with Table 2, holding "
                    "torques, open-loop NRMSE, the mass-proportional damping term, mesh "
                    "convergence. Ends with a verdict: modes within "
                    f"{100 * MODE_TOLERANCE:g} %, open-loop alpha NRMSE within "
                    f"{100 * ALPHA_NRMSE_TOLERANCE:g} %, C1 and C3 within "
                    f"{100 * GAUGE_NRMSE_TOLERANCE:g} %; exit status 1 when a check fails.\n\nWith --out DIR writes "
                    "DIR/report.md, DIR/validation.json, DIR/modes.png, DIR/open_loop.png, "
                    "DIR/mesh_convergence.png and DIR/summary.json; without --out it writes "
                    "nothing.")
    add_common(p, model=False,
               out="directory for report.md, validation.json, the PNGs and summary.json "
                   "(default: write nothing)")
    p.add_argument("--quick", action="store_true",
                   help="coarse meshes and steps (seconds; the comparison mesh is then finer, "
                        "not converged)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from validation.campaign import Interrupted, validate
    from validation.report import text_tables, write_report
    console = Console(args)
    configuration = load(args)
    out = output_dir(args.out, console) if args.out is not None else None
    try:
        with stop_on_sigint() as stop:
            v = validate(configuration, quick=args.quick, progress=console.note, stop=stop)
    except Interrupted as exc:
        if out is not None:
            out.finish({"status": "interrupted", "message": f"stopped before: {exc}"})
        console.warn(f"interrupted before '{exc}'; nothing of the comparison is reported"
                     + (f" (kept {args.out} with status interrupted)" if out else ""))
        return EXIT_INTERRUPTED
    except BaseException:
        if out is not None and not out.finished:
            out.discard()
        raise
    summary = v.summary_json()
    if out is not None:
        for path in write_report(v, out.path):
            console.note(f"wrote {path.name}")
        summary["out"] = str(out.finish({"status": "completed", "passed": v.passed,
                                         "verdict": v.verdict()}))
    if args.json:
        console.emit_json(summary)
    else:
        print(text_tables(v))
        print("verdict: " + ("every check passed" if v.passed else "a check FAILED"))
    return EXIT_OK if v.passed else EXIT_CHECK_FAILED
