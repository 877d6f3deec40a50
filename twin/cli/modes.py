"""``twin modes``: linearised natural frequencies about a static equilibrium."""

from __future__ import annotations

import argparse
import math

from model_builder.engines import compute_modes, default_mesh
from model_builder.engines import CRANK_CASES
from twin.cli.checks import check_crank_angle, load_checked
from twin.cli.common import (EXIT_OK, Console, HelpFormatter, add_common, count_type,
                             number_type)

MAX_MODES = 60


def add_parser(sub) -> None:
    p = sub.add_parser("modes", formatter_class=HelpFormatter,
                       help="linearised natural frequencies about a static equilibrium",
                       description="Natural frequencies (Hz) of the model linearised about its "
                                   "static equilibrium at crank angle --alpha, with the link "
                                   "holding most of each mode's strain energy. Writes nothing.")
    add_common(p)
    p.add_argument("--alpha", type=number_type(-180.0, 180.0), default=0.0, metavar="DEG",
                   help="measured crank angle of the equilibrium, deg")
    p.add_argument("--crank", choices=CRANK_CASES, default="free",
                   help="free: motor torque held (the controlled case); locked: crank angle held")
    p.add_argument("--count", type=count_type(1, MAX_MODES), default=6,
                   help="how many frequencies to list")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    console = Console(args)
    configuration = load_checked(args, console)
    spec = configuration.linkage
    alpha = math.radians(args.alpha)
    check_crank_angle(spec, alpha, "--alpha", console)
    result = compute_modes(args.model, spec, alpha, args.crank, args.mesh)
    report = result.as_json(args.count)
    if args.json:
        console.emit_json(report)
        return EXIT_OK
    mesh = args.mesh or default_mesh(args.model, spec)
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
    return EXIT_OK
