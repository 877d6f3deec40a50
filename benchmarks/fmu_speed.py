"""The exported FMU's speed against `twin simulate`: the same open-loop work, in one run.

The work: 1.5 s of rocking under the holding torque + 0.2 N m at 2 Hz (the phase of
:class:`~twin.loop.experiments.RockingTorque`), 2 ms communication steps, the spec's default
ERLS mesh and step.  Timed side by side, best of ``--repeat`` runs each, one thread:

1. ``twin simulate``'s path: :func:`~twin.loop.experiments.open_loop` on an
   :class:`~model_builder.erls.ErlsPlant` (the Plant protocol, one Python call per tick);
2. the FMU stepped by a minimal master (:class:`~twin.fmu.host.FmuPlant` in the same
   ``open_loop``: per tick one fmi2SetReal, fmi2DoStep, fmi2GetReal through fmpy's ctypes and
   pythonfmu's binary), instantiation and initialisation timed apart;
3. ``fmpy.simulate_fmu`` on the FMU with the programme as its input, recording every output
   (what a user of fmpy runs; extraction, instantiation and fmpy's own result recording
   included).

The FMU's outputs are checked against the plant's on the same work (alpha's largest
difference).  Run: ``.venv/bin/python benchmarks/fmu_speed.py [--repeat N] [--json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from model_builder.erls import ErlsPlant, build_erls, modes  # noqa: E402
from twin.fmu.export import export_fmu  # noqa: E402
from twin.fmu.host import FmuPlant  # noqa: E402
from twin.loop.configuration import load_configuration  # noqa: E402
from twin.loop.experiments import RockingTorque, open_loop, warm_up  # noqa: E402

DURATION_S = 1.5


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per path (best counts)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    configuration = load_configuration()
    spec = configuration.linkage
    tick = configuration.sampling_time_s
    warm_up(configuration)
    programme = RockingTorque(rigid_rate_1_per_s=modes(build_erls(spec), 0.0).rigid_rate_1_per_s)
    n_ticks = round(DURATION_S / tick)
    times = np.arange(n_ticks + 1) * tick
    signal = np.array([(t, programme(t)) for t in times],
                      dtype=[("time", float), ("torque_nm", float)])
    report: dict = {"duration_s": DURATION_S, "tick_s": tick, "mesh": list(spec.erls_mesh),
                    "repeat": args.repeat}
    with tempfile.TemporaryDirectory(prefix="fmu-bench-") as scratch:
        path = Path(scratch) / "twin.fmu"
        t0 = time.perf_counter()
        export_fmu(path, configuration)
        report["export_s"] = time.perf_counter() - t0

        plant_runs = [open_loop(ErlsPlant(spec, link_points=False), programme, DURATION_S, tick)
                      for _ in range(args.repeat)]
        report["twin_simulate_wall_s"] = min(r.wall_time_s for r in plant_runs)

        fmu_walls, setup, reference = [], [], plant_runs[0].rows[:, 2]
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            with FmuPlant(path) as fmu_plant:
                t1 = time.perf_counter()
                run = open_loop(fmu_plant, programme, DURATION_S, tick)
                setup.append(t1 - t0)
            fmu_walls.append(run.wall_time_s)
            report["fmu_alpha_max_difference_rad"] = float(np.max(np.abs(
                run.rows[:, 2] - reference)))
        report["fmu_master_wall_s"] = min(fmu_walls)
        report["fmu_instantiate_s"] = min(setup)

        from fmpy import simulate_fmu
        walls = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            simulate_fmu(str(path), stop_time=DURATION_S, step_size=tick, output_interval=tick,
                         input=signal)
            walls.append(time.perf_counter() - t0)
        report["fmpy_simulate_fmu_wall_s"] = min(walls)
    for key in ("twin_simulate", "fmu_master", "fmpy_simulate_fmu"):
        report[f"{key}_x_real_time"] = DURATION_S / report[f"{key}_wall_s"]
    report["fmu_master_per_tick_us"] = report["fmu_master_wall_s"] / n_ticks * 1e6
    report["twin_simulate_per_tick_us"] = report["twin_simulate_wall_s"] / n_ticks * 1e6
    report["slowdown_fmu_master"] = report["fmu_master_wall_s"] / report["twin_simulate_wall_s"]
    report["slowdown_fmpy_simulate_fmu"] = (report["fmpy_simulate_fmu_wall_s"]
                                            / report["twin_simulate_wall_s"])
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"1.5 s open loop, {n_ticks} ticks of {tick * 1e3:g} ms, mesh "
          f"{','.join(map(str, spec.erls_mesh))}, best of {args.repeat}")
    for key, label in (("twin_simulate", "twin simulate (open_loop on ErlsPlant)"),
                       ("fmu_master", "FMU, minimal master (FmuPlant)"),
                       ("fmpy_simulate_fmu", "FMU, fmpy.simulate_fmu")):
        print(f"  {label:<40} {report[f'{key}_wall_s']:.3f} s  "
              f"{report[f'{key}_x_real_time']:7.1f}x real time")
    print(f"  FMU per tick {report['fmu_master_per_tick_us']:.1f} us against "
          f"{report['twin_simulate_per_tick_us']:.1f} us; instantiate + import "
          f"{report['fmu_instantiate_s']:.2f} s; export {report['export_s']:.1f} s; "
          f"alpha max difference {report['fmu_alpha_max_difference_rad']:.1e} rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
