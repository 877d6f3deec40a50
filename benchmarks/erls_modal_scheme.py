"""The modal twin's six-stage Runge-Kutta scheme: how it was chosen, and what it changes against
the classical RK4 at 1 ms (``docs/architecture.md``, "The modal ERLS twin", eq. (M11)).

1. **The stability polynomial.**  An s-stage explicit method of order 4 has the stability
   function R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 + g5 z^5 + g6 z^6 (six stages); over a grid of
   (g5, g6) it reports the longest interval of the imaginary axis where |R| <= 1 and the phase
   error and amplitude per step at w h = 0.92 (the crank mode, 73 Hz, at 2 ms), and picks among
   the intervals of at least 4.6 the one of least phase plus amplitude error.
2. **The tableau.**  The eight order-4 conditions plus b A^3 c = g5 and b A^4 c = g6, solved by
   least squares from random starts (seeded); among the solutions with nodes in [0, 1] and
   non-negative weights, the one of smallest largest coefficient: the kernels'
   :data:`~model_builder.erls_modal.kernels.RK64_A` / ``RK64_B`` with the pinned scipy (the
   conditions leave a ten-parameter family; another scipy may land on another member, which is
   why the difference is printed; ``tests/test_modal_scheme.py`` checks the kernels' tableau on
   its own).
3. **The twin on it** (``--twin``): the open-loop NRMSE of both schemes against the full ERLS at
   6.25e-5 s, the Table 4 features of the closed-loop step, and the closed-loop step's time per
   tick, the two schemes interleaved in one process (best of ``--repeats``).

Run: ``.venv/bin/python benchmarks/erls_modal_scheme.py [--twin] [--repeats N]``
"""

from __future__ import annotations

import argparse
import cmath

import numpy as np
from scipy.optimize import least_squares

TAYLOR4 = [1.0, 1.0, 1 / 2, 1 / 6, 1 / 24]
CRANK_WH = 0.92


def imaginary_interval(coefficients, y_max: float = 7.0) -> float:
    """The largest y with |R(i y')| <= 1 for every y' <= y."""
    y = np.linspace(1e-3, y_max, 70000)
    r = np.polyval(coefficients[::-1], 1j * y)
    bad = np.abs(r) > 1.0 + 1e-12
    return float(y[np.argmax(bad)]) if bad.any() else y_max


def phase_and_amplitude(coefficients, wh: float) -> tuple[float, float]:
    """Relative frequency error and |R| per step for an undamped oscillation at w h."""
    r = np.polyval(coefficients[::-1], 1j * wh)
    return cmath.phase(r) / wh - 1.0, abs(r)


def pick_polynomial() -> tuple[float, float]:
    found = []
    for g5 in np.linspace(0.004, 0.0083, 87):
        for g6 in np.linspace(0.0, 0.0014, 57):
            c = [*TAYLOR4, g5, g6]
            interval = imaginary_interval(c)
            if interval >= 4.6:
                phase, amplitude = phase_and_amplitude(c, CRANK_WH)
                found.append((abs(phase) + 1.0 - amplitude, g5, g6, interval))
    _, g5, g6, interval = min(found)
    return float(g5), float(g6)


def solve_tableau(g5: float, g6: float, starts: int = 400, seed: int = 1):
    """(A, b) of a six-stage explicit method of order 4 with b A^3 c = g5, b A^4 c = g6."""
    s = 6
    lower = [(i, j) for i in range(s) for j in range(i)]

    def unpack(p):
        A = np.zeros((s, s))
        for k, (i, j) in enumerate(lower):
            A[i, j] = p[k]
        return A, p[len(lower):]

    def conditions(p):
        A, b = unpack(p)
        c = A.sum(axis=1)
        Ac = A @ c
        return np.array([b.sum() - 1, b @ c - 1 / 2, b @ c**2 - 1 / 3, b @ Ac - 1 / 6,
                         b @ c**3 - 1 / 4, b @ (c * Ac) - 1 / 8, b @ (A @ c**2) - 1 / 12,
                         b @ (A @ Ac) - 1 / 24, b @ A @ A @ Ac - g5, b @ A @ A @ A @ Ac - g6])

    rng = np.random.default_rng(seed)
    best = None
    for _ in range(starts):
        fit = least_squares(conditions, rng.uniform(0.0, 0.6, len(lower) + s), xtol=1e-15,
                            ftol=1e-15, gtol=1e-15)
        if np.max(np.abs(fit.fun)) > 1e-13:
            continue
        A, b = unpack(fit.x)
        c = A.sum(axis=1)
        if np.all((c >= -1e-12) & (c <= 1 + 1e-12)) and np.all(b >= -1e-12):
            size = float(np.max(np.abs(fit.x)))
            if best is None or size < best[0]:
                best = (size, A, b)
    return best[1], best[2]


def twin_figures(repeats: int) -> None:
    from model_builder.erls import ErlsPlant
    from model_builder.erls_modal import ModalErlsPlant, build_modal
    from twin.loop.configuration import load_configuration
    from twin.loop.experiments import open_loop, run_step, warm_up
    from twin.loop.metrics import step_run_features
    from validation.campaign import OpenLoopCase
    from validation.engine_response import nrmse
    configuration = load_configuration()
    spec, T, case = configuration.linkage, configuration.sampling_time_s, OpenLoopCase()
    warm_up(configuration, "erls-modal")
    twins = {s: build_modal(spec, scheme=s) for s in ("rk6-4", "rk4")}
    ref = open_loop(ErlsPlant(spec, max_step_s=6.25e-5, link_points=False), case.step,
                    case.duration_s, T, alpha0_rad=case.alpha0_rad)
    ref_features = vars(step_run_features(run_step(
        configuration, plant=ErlsPlant(spec, max_step_s=6.25e-5, link_points=False))))
    for name, twin in twins.items():
        run = open_loop(ModalErlsPlant(spec, model=twin, link_points=False), case.step,
                        case.duration_s, T, alpha0_rad=case.alpha0_rad)
        err = nrmse(run, ref)
        features = vars(step_run_features(run_step(
            configuration, plant=ModalErlsPlant(spec, model=twin, link_points=False))))
        table4 = {k: features[k] / ref_features[k] - 1.0 for k in
                  ("overshoot_pct", "settling_time_s", "rise_time_s", "response_time_s")}
        print(f"{name} at {twin.max_step_s * 1e3:g} ms ({twin.n_slow} of {twin.m} slow): "
              "open-loop NRMSE " + ", ".join(f"{k} {100 * v:.4f} %" for k, v in err.items())
              + "; Table 4 largest " + f"{100 * max(map(abs, table4.values())):.3f} %")
    walls = {name: [] for name in twins}
    for _ in range(repeats):
        for name, twin in twins.items():
            run = run_step(configuration, plant=ModalErlsPlant(spec, model=twin,
                                                               link_points=False))
            walls[name].append(run.wall_time_s)
            assert run.status == "completed", run.message
    ticks = round(1.5 / T) + 1
    for name, w in walls.items():
        print(f"{name}: {1e6 * min(w) / ticks:.3f} us per closed-loop tick, "
              f"{1.5 / min(w):.0f}x real time (best of {repeats}, interleaved)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--twin", action="store_true", help="also the twin's figures")
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args()
    for name, c in (("classical RK4", TAYLOR4),):
        phase, amplitude = phase_and_amplitude(c, CRANK_WH)
        print(f"{name}: imaginary interval {imaginary_interval(c):.3f}; at w h {CRANK_WH}: "
              f"phase {100 * phase:+.3f} %, |R| {amplitude:.5f}")
    g5, g6 = pick_polynomial()
    c = [*TAYLOR4, g5, g6]
    phase, amplitude = phase_and_amplitude(c, CRANK_WH)
    print(f"six stages, g5 {g5:.6g}, g6 {g6:.6g}: imaginary interval "
          f"{imaginary_interval(c):.3f}; at w h {CRANK_WH}: phase {100 * phase:+.3f} %, "
          f"|R| {amplitude:.5f}")
    from model_builder.erls_modal.kernels import RK64_A, RK64_B
    A, b = solve_tableau(g5, g6)
    print("solved A (lower part):", np.array2string(A[1:, :5], precision=17))
    print("solved b:", np.array2string(b, precision=17))
    print(f"largest difference to the kernels' tableau: "
          f"{max(np.max(np.abs(A[:, :5] - RK64_A)), np.max(np.abs(b - RK64_B))):.2e}")
    if args.twin:
        twin_figures(args.repeats)


if __name__ == "__main__":
    main()
