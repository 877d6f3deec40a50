"""``twin export-fmu``: the ERLS plant as an FMI 2.0 co-simulation FMU (docs/fmu.md)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from twin.cli.checks import check_crank_angle, load_checked
from twin.cli.common import (EXIT_CHECK_FAILED, EXIT_OK, Console, HelpFormatter, add_common,
                             mesh_type, number_type)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export-fmu", formatter_class=HelpFormatter,
        help="package the ERLS plant as an FMI 2.0 co-simulation FMU",
        description="Write OUT.fmu: the ERLS plant of --spec as an FMI 2.0 co-simulation FMU "
                    "built with pythonfmu, for fmpy, OpenModelica (OMSimulator), Simulink's "
                    "FMU Import block or any FMI master. Input torque_nm is added to the "
                    "holding torque of the static equilibrium at the parameter alpha0_deg "
                    "(output holding_torque_nm), as `twin simulate --torque`; outputs alpha, "
                    "its rate, C1..C3 and the links' tip and mid-link deflections; parameters "
                    "EJ, lumped masses and inertias, Rayleigh damping, motor friction. A "
                    "doStep of any size is integrated at the plant's own step. The spec file "
                    "and its SHA-256 are embedded (resources/spec.toml, named in the "
                    "description). The FMU runs Python: the project's environment must be "
                    "importable where it runs (docs/fmu.md). The written FMU is checked by "
                    "fmpy's validation (exit 1 if it reports a problem).")
    p.add_argument("fmu", type=Path, metavar="OUT.fmu", help="the FMU file to write (replaced "
                   "if it exists)")
    add_common(p, model=False)
    p.add_argument("--model", choices=("erls",), default="erls",
                   help="the plant the FMU carries (the ERLS model)")
    p.add_argument("--mesh", type=mesh_type, default=None, metavar="N1,N2,N3",
                   help="ERLS elements on crank,coupler,follower (default: the spec's [mesh] "
                        "erls_elements)")
    p.add_argument("--with-sensors", action="store_true",
                   help="also output the rig's signals through the signal chain of `twin run`: "
                        "encoder counter after the drive's low-pass, unwrapped sectors, ADC "
                        "codes of C1 and C3")
    p.add_argument("--alpha0", type=number_type(-180.0, 180.0), default=0.0, metavar="DEG",
                   help="start value of the alpha0_deg parameter (the initial equilibrium), deg")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    configuration = load_checked(args, console)
    check_crank_angle(configuration.linkage, math.radians(args.alpha0), "--alpha0", console)
    from twin.fmu.export import export_fmu
    console.note(f"export-fmu: building {args.fmu} (ERLS, spec {args.spec})")
    exported = export_fmu(args.fmu, configuration, mesh=args.mesh,
                          with_sensors=args.with_sensors, alpha0_deg=args.alpha0)
    record = exported.record
    report = {"status": "completed" if not exported.problems else "failed",
              "fmu": str(exported.path), "size_bytes": exported.path.stat().st_size,
              "fmi_version": "2.0", "model": record["model"], "mesh": record["mesh"],
              "with_sensors": record["with_sensors"], "spec": record["spec"]["file"],
              "spec_sha256": exported.spec_sha256, "validation_problems": list(exported.problems),
              "python": record["environment"]["python"],
              "environment": record["environment"]["prefix"]}
    for problem in exported.problems:
        console.warn(f"fmpy validation: {problem}")
    if args.json:
        console.emit_json(report)
    else:
        print(f"{report['status']}: {exported.path} ({report['size_bytes'] / 1024:.0f} KiB), "
              f"FMI 2.0 co-simulation, ERLS mesh {','.join(map(str, record['mesh']))}"
              f"{' with the rig signals' if record['with_sensors'] else ''}\n"
              f"spec {record['spec']['file']} sha256 {exported.spec_sha256}\n"
              f"fmpy validation: {len(exported.problems) or 'no'} problem(s)\n"
              f"runs with Python {record['environment']['python']} and the project's "
              f"environment {record['environment']['prefix']} (docs/fmu.md)")
    return EXIT_OK if not exported.problems else EXIT_CHECK_FAILED
