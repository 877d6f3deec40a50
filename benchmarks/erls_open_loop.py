"""ERLS open-loop benchmark: 1.5 s of rocking under the holding torque + 0.2 N m at 2 Hz.

1. Converged accuracy: the response is computed with integration steps of 1, 0.5, 0.25 and
   0.125 ms; the first three elastic frequencies are measured from the curvature signals (the
   gauge on the link that dominates each mode); the converged step is the largest one whose
   frequencies differ from those at half the step by less than 0.5 %.
2. Speed at that step: wall time of the 1.5 s run (best of 3, one thread), its ratio to the
   simulated time, and the same work on the Exudyn reference plant in the same run.

Run: ``.venv/bin/python benchmarks/erls_open_loop.py [--json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from model_builder.engines import make_plant  # noqa: E402
from model_builder.erls import build_erls, modes  # noqa: E402
from model_builder.erls_plant import ErlsPlant  # noqa: E402
from model_builder.spec import load_spec  # noqa: E402
from validation.scenarios import RockingTorque  # noqa: E402
from validation.spectra import peak_frequency  # noqa: E402

TICK_S = 2e-3
DURATION_S = 1.5
STEPS_S = (1e-3, 5e-4, 2.5e-4, 1.25e-4)
FREQ_TOL = 5e-3
BAND_HZ = 6.0


def rocking_run(plant, torque: RockingTorque) -> tuple[float, np.ndarray]:
    """Run 1.5 s from equilibrium at alpha = 0; returns (wall s, samples [t, alpha, C1..C3])."""
    plant.reset(0.0)
    n = round(DURATION_S / TICK_S)
    out = np.empty((n, 5))
    t0 = time.perf_counter()
    for k in range(n):
        m = plant.advance(torque(k * TICK_S), TICK_S)
        out[k] = (m.t_s, m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m)
    return time.perf_counter() - t0, out


def measured_frequencies(samples: np.ndarray, targets: list[tuple[float, int]]) -> np.ndarray:
    """First elastic frequencies (Hz) from the gauge of each mode's dominant link."""
    return np.array([peak_frequency(samples[:, 0], samples[:, 2 + link],
                                    (f - BAND_HZ, f + BAND_HZ)) for f, link in targets])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    spec = load_spec()
    linear = modes(build_erls(spec), 0.0)
    targets = [(f, int(np.argmax(sh))) for f, sh in
               zip(linear.frequencies_hz[:3], linear.link_shares[:3])]
    hold = ErlsPlant(spec)
    hold.reset(0.0)
    torque = RockingTorque(hold.holding_torque_nm, 0.2, 2.0, linear.rigid_rate_1_per_s)

    freqs = {}
    for h in STEPS_S:
        freqs[h] = measured_frequencies(rocking_run(ErlsPlant(spec, max_step_s=h), torque)[1],
                                        targets)
        print(f"step {h * 1e3:.3f} ms: response frequencies "
              f"{', '.join(f'{f:.3f}' for f in freqs[h])} Hz", file=sys.stderr)
    converged = [h for h, h2 in zip(STEPS_S, STEPS_S[1:])
                 if np.max(np.abs(freqs[h] / freqs[h2] - 1)) < FREQ_TOL]
    if not converged:
        print("no step size met the 0.5 % frequency criterion", file=sys.stderr)
        return 1
    step = converged[0]

    def best_of_3(make):
        runs = [rocking_run(make(), torque) for _ in range(3)]
        return min(r[0] for r in runs), runs[-1][1]

    erls_wall, erls_out = best_of_3(lambda: ErlsPlant(spec, max_step_s=step))
    exu_wall, exu_out = best_of_3(lambda: make_plant("exudyn", spec))
    result = {
        "converged_step_s": step,
        "response_frequencies_hz": {f"{h:.6g}": list(map(float, f)) for h, f in freqs.items()},
        "simulated_s": DURATION_S,
        "erls_wall_s": erls_wall,
        "erls_real_time_ratio": DURATION_S / erls_wall,
        "erls_mesh": list(spec.erls_mesh),
        "exudyn_wall_s": exu_wall,
        "exudyn_real_time_ratio": DURATION_S / exu_wall,
        "exudyn_mesh": list(spec.exudyn_mesh),
        "erls_speedup_vs_exudyn": exu_wall / erls_wall,
        "alpha_range_deg": [math.degrees(erls_out[:, 1].min()),
                            math.degrees(erls_out[:, 1].max())],
    }
    if args.json:
        json.dump(result, sys.stdout)
        print()
        return 0
    print(f"converged step {step * 1e3:g} ms (first three response frequencies change < 0.5 % "
          f"at half the step)")
    print(f"{'engine':<8} {'mesh':<8} {'wall (s)':>9} {'simulated (s)':>14} {'x real time':>12}")
    for name, wall in (("erls", erls_wall), ("exudyn", exu_wall)):
        mesh = ",".join(map(str, result[f"{name}_mesh"]))
        print(f"{name:<8} {mesh:<8} {wall:>9.3f} {DURATION_S:>14.2f} {DURATION_S / wall:>12.1f}")
    print(f"ERLS is {result['erls_speedup_vs_exudyn']:.1f}x faster than Exudyn on the same work; "
          f"crank rocked between {result['alpha_range_deg'][0]:.2f} and "
          f"{result['alpha_range_deg'][1]:.2f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
