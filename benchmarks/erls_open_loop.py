"""ERLS open-loop benchmark: 1.5 s of rocking under the holding torque + 0.2 N m at 2 Hz.

1. Converged accuracy, for each engine: the response is computed with integration steps of 1,
   0.5, 0.25 and 0.125 ms; the first three elastic frequencies are measured from the curvature
   signals (the gauge on the link that dominates each mode); the converged step is the largest
   one whose frequencies differ from those at half the step by less than 0.5 %.
2. Speed: wall time of the 1.5 s run (best of 3, one thread) and its ratio to the simulated
   time, for each engine at its converged step and at its plant default step; the ERLS-to-Exudyn
   ratio of wall times on the same work, measured in this run.

Run: ``.venv/bin/python benchmarks/erls_open_loop.py [--json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

from model_builder.engines import make_plant  # noqa: E402
from model_builder.erls import ErlsPlant, build_erls, modes  # noqa: E402
from model_builder.exudyn_model import ExudynPlant  # noqa: E402
from twin.loop.configuration import load_configuration  # noqa: E402
from twin.loop.experiments import RockingTorque, open_loop, warm_up  # noqa: E402
from validation.spectra import response_frequencies  # noqa: E402

CONFIGURATION = load_configuration()
TICK_S = CONFIGURATION.sampling_time_s
DURATION_S = 1.5
STEPS_S = (1e-3, 5e-4, 2.5e-4, 1.25e-4)
FREQ_TOL = 5e-3


def rocking_run(plant, torque: RockingTorque) -> tuple[float, np.ndarray]:
    """Run 1.5 s from equilibrium at alpha = 0; returns (wall s, samples [t, alpha, C1..C3])."""
    run = open_loop(plant, torque, DURATION_S, TICK_S)
    if run.status != "completed":
        raise SystemExit(f"benchmark run {run.status}: {run.message}")
    return run.wall_time_s, np.delete(run.rows, 1, axis=1)


def converged_step(make, torque, linear, label) -> tuple[float | None, dict]:
    """Largest step meeting the 0.5 % criterion, and the frequencies measured at every step."""
    freqs = {}
    for h in STEPS_S:
        out = rocking_run(make(h), torque)[1]
        freqs[h] = np.array(list(response_frequencies(out[:, 0], out[:, 2:5], linear).values()))
        print(f"{label} step {h * 1e3:.3f} ms: response frequencies "
              f"{', '.join(f'{f:.3f}' for f in freqs[h])} Hz", file=sys.stderr)
    ok = [h for h, h2 in zip(STEPS_S, STEPS_S[1:])
          if np.max(np.abs(freqs[h] / freqs[h2] - 1)) < FREQ_TOL]
    return (ok[0] if ok else None), freqs


def best_wall(make, torque) -> float:
    return min(rocking_run(make(), torque)[0] for _ in range(3))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    spec = CONFIGURATION.linkage
    compile_s = warm_up(CONFIGURATION)
    linear = modes(build_erls(spec), 0.0)
    torque = RockingTorque(0.2, 2.0, linear.rigid_rate_1_per_s)
    makers = {
        "erls": lambda h=None: (ErlsPlant(spec) if h is None else ErlsPlant(spec, max_step_s=h)),
        "exudyn": lambda h=None: (make_plant("exudyn", spec) if h is None
                                  else ExudynPlant(spec, max_step_s=h)),
    }
    rows = []
    result = {"simulated_s": DURATION_S, "jit_compile_s": compile_s, "engines": {}}
    for name, make in makers.items():
        step, freqs = converged_step(make, torque, linear, name)
        default_step = make().max_step_s
        entry = {"mesh": list(spec.erls_mesh if name == "erls" else spec.exudyn_mesh),
                 "converged_step_s": step, "default_step_s": default_step,
                 "response_frequencies_hz": {f"{h:.6g}": list(map(float, f))
                                             for h, f in freqs.items()}}
        for label, h in (("converged", step), ("default", default_step)):
            if h is None:
                continue
            wall = best_wall(lambda: make(h), torque)
            entry[f"{label}_wall_s"] = wall
            entry[f"{label}_real_time_ratio"] = DURATION_S / wall
            rows.append((name, label, h, wall))
        result["engines"][name] = entry
    e, x = result["engines"]["erls"], result["engines"]["exudyn"]
    for label in ("converged", "default"):
        if f"{label}_wall_s" in e and f"{label}_wall_s" in x:
            result[f"erls_speedup_{label}"] = x[f"{label}_wall_s"] / e[f"{label}_wall_s"]
    if args.json:
        json.dump(result, sys.stdout)
        print()
        return 0
    print("1.5 s open loop, holding torque + 0.2 N m at 2 Hz; converged = largest step whose first "
          "three response frequencies change < 0.5 % at half the step")
    print(f"{'engine':<8} {'mesh':<9} {'setting':<10} {'step (ms)':>9} {'wall (s)':>9} "
          f"{'x real time':>12}")
    for name, label, h, wall in rows:
        mesh = ",".join(map(str, result["engines"][name]["mesh"]))
        print(f"{name:<8} {mesh:<9} {label:<10} {h * 1e3:>9.3f} {wall:>9.3f} "
              f"{DURATION_S / wall:>12.1f}")
    for label in ("converged", "default"):
        if f"erls_speedup_{label}" in result:
            print(f"ERLS / Exudyn speed at the {label} steps: "
                  f"{result[f'erls_speedup_{label}']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
