"""What the modal ERLS twin's basis, mode count, step and grid must be: the measurements behind
``docs/architecture.md``, "The modal ERLS twin".

Every variant runs ``twin validate``'s open loop (holding torque + 0.3 N m from 0.1 s, 0.6 s of
2 ms ticks) against the full ERLS on the same mesh at a converged step (1.5625e-5 s: its NRMSE
against 6.25e-5 s is C1 0.23 %, alpha 0.005 %), and is linearised at 0, 22.5 and 45 deg (first
three modes, crank free and locked, against the full ERLS's).

1. **Basis**: Phi fixed at the rest pose (3 modes; 3 modes and the static shapes) against the
   pose-scheduled basis without and with the transport terms.  A fixed basis breaks the
   identity mass the compiled step relies on, so its rows come from a dense Galerkin
   projection of eq. (23) integrated by scipy's DOP853 to 1e-10 (slow: minutes).
2. **Mode count** 1..8 at the default step: errors, slow/fast split, speed of the closed-loop
   step (compiled loop, best of five).
3. **Step** 2, 1, 0.5 ms at 3 modes: the slow/fast split it implies, errors, speed.
4. **Grid** 1, 2, 4 deg: errors and build time.

Run: ``.venv/bin/python benchmarks/erls_modal_basis.py [--skip-fixed] [--json]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp

from model_builder.erls import ErlsPlant, build_erls, measure, modes
from model_builder.erls_modal import ModalErlsPlant, build_modal, modal_modes
from model_builder.erls_modal.basis import STATIC_LOADS, elastic_block
from model_builder.erls_modal.reduction import equation_parts
from twin.loop.configuration import load_configuration
from twin.loop.experiments import open_loop, run_step
from validation.campaign import OpenLoopCase

CONFIGURATION = load_configuration()
SPEC = CONFIGURATION.linkage
T = CONFIGURATION.sampling_time_s
CASE = OpenLoopCase()
REFERENCE_STEP_S = 1.5625e-5


def nrmse(signals: np.ndarray, reference: np.ndarray) -> list[float]:
    """RMS of the difference over the reference's range, alpha, C1, C2, C3 (as ``twin
    validate``'s)."""
    return (np.sqrt(np.mean((signals - reference) ** 2, axis=0))
            / np.ptp(reference, axis=0)).tolist()


def reference_signals() -> np.ndarray:
    run = open_loop(ErlsPlant(SPEC, max_step_s=REFERENCE_STEP_S, link_points=False), CASE.step,
                    CASE.duration_s, T, alpha0_rad=CASE.alpha0_rad)
    assert run.status == "completed", run.message
    return run.signals


def modes_error(twin) -> float:
    full = build_erls(SPEC, twin.mesh)
    return max(float(np.max(np.abs(modal_modes(twin, math.radians(a), c).frequencies_hz[:3]
                                   / modes(full, math.radians(a), c).frequencies_hz[:3] - 1)))
               for a in (0.0, 22.5, 45.0) for c in ("free", "locked"))


def product_variant(reference: np.ndarray, **build) -> dict:
    """Errors, split, build time and closed-loop speed of a modal twin built with ``build``."""
    t0 = time.perf_counter()
    twin = build_modal(SPEC, None, **build)
    build_s = time.perf_counter() - t0
    run = open_loop(ModalErlsPlant(SPEC, model=twin, link_points=False), CASE.step,
                    CASE.duration_s, T, alpha0_rad=CASE.alpha0_rad)
    walls = [run_step(CONFIGURATION, plant=ModalErlsPlant(SPEC, model=twin, link_points=False)
                      ).wall_time_s for _ in range(5)]
    return {**{k: v for k, v in build.items()}, "coordinates": twin.m, "slow": twin.n_slow,
            "step_s": twin.max_step_s, "build_s": build_s,
            "modes_max_rel_diff": modes_error(twin),
            "nrmse": nrmse(run.signals, reference) if run.status == "completed" else None,
            "x_realtime": 1.5 / min(walls)}


# --- the fixed basis: a dense Galerkin projection of eq. (23) --------------------------------

def fixed_basis(model, q_rad: float, n_modes: int, statics: bool) -> np.ndarray:
    """The held-q modes at ``q_rad`` (and the static shapes), M-orthonormal, kept for every
    pose."""
    M, K, loads = elastic_block(model, q_rad)
    _, shapes = scipy.linalg.eigh(K, M, subset_by_index=(0, n_modes - 1))
    columns = [shapes] + ([np.linalg.solve(K, loads[n])[:, None] for n in STATIC_LOADS]
                          if statics else [])
    B = np.hstack(columns)
    L = np.linalg.cholesky(B.T @ M @ B)
    return B @ np.linalg.inv(L).T


def dense_accelerations(model, phi: np.ndarray, x: np.ndarray, v: np.ndarray, torque: float):
    """[eta'', q''] of eq. (23) on u_in = Phi eta with Phi constant: Pi Mhat P z'' = Pi F."""
    p = equation_parts(model, float(x[-1]))
    m = phi.shape[1]
    P = np.zeros((phi.shape[0] + 1, m + 1))
    P[:-1, :m] = phi
    P[-1, m] = 1.0
    u_rate = phi @ v[:m]
    force = (p.gravity + torque * p.torque - v[m] ** 2 * p.centripetal
             - (v[m] * p.coriolis + p.damping) @ u_rate - p.stiffness @ (phi @ x[:m]))
    return np.linalg.solve(P.T @ p.mass @ P, P.T @ force)


def fixed_variant(reference: np.ndarray, n_modes: int, statics: bool) -> dict:
    model = build_erls(SPEC)
    rest = ErlsPlant(SPEC)
    rest.reset(CASE.alpha0_rad)
    q0 = float(rest.state[0][-1])
    phi = fixed_basis(model, q0, n_modes, statics)
    m = phi.shape[1]
    # the static equilibrium on the basis, as the full ERLS's at alpha0
    p = equation_parts(model, q0)
    torque0 = rest.holding_torque_nm
    eta = np.linalg.solve(phi.T @ p.stiffness[:-1] @ phi,
                          phi.T @ (p.gravity[:-1] + torque0 * p.torque[:-1]))
    y = np.concatenate([eta, [q0], np.zeros(m + 1)])
    rows = []
    for k in range(round(CASE.duration_s / T) + 1):
        x = y[:m + 1]
        alpha, c, _ = measure(model, np.append(phi @ x[:m], x[m]))
        rows.append([alpha, *c])
        torque = torque0 + CASE.step(k * T)

        def rhs(_t, z, torque=torque):
            return np.concatenate([z[m + 1:], dense_accelerations(model, phi, z[:m + 1],
                                                                  z[m + 1:], torque)])
        y = solve_ivp(rhs, (0.0, T), y, method="DOP853", rtol=1e-10, atol=1e-13).y[:, -1]
    return {"basis": "fixed at rest", "n_modes": n_modes, "static_shapes": statics,
            "nrmse": nrmse(np.array(rows)[:reference.shape[0]], reference)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--skip-fixed", action="store_true",
                        help="leave out the fixed-basis variants (minutes each)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    reference = reference_signals()
    say = (lambda text: print(text, file=sys.stderr, flush=True))
    result: dict = {"basis": [], "modes": [], "step": [], "grid": []}
    if not args.skip_fixed:
        for statics in (False, True):
            say(f"fixed basis, 3 modes{' + static shapes' if statics else ''}")
            result["basis"].append(fixed_variant(reference, 3, statics))
    for transport in (False, True):
        say(f"pose-scheduled basis, transport {transport}")
        result["basis"].append({"basis": "pose-scheduled",
                                **product_variant(reference, transport=transport)})
    for n_modes in (1, 2, 3, 4, 6, 8):
        say(f"{n_modes} modes")
        try:
            result["modes"].append(product_variant(reference, n_modes=n_modes))
        except Exception as exc:                   # a refused count is a result too
            result["modes"].append({"n_modes": n_modes, "refused": str(exc)})
    for step in (2e-3, 1e-3, 5e-4):
        say(f"step {step * 1e3:g} ms")
        result["step"].append(product_variant(reference, max_step_s=step))
    for grid in (1.0, 2.0, 4.0):
        say(f"grid {grid:g} deg")
        result["grid"].append(product_variant(reference, grid_step_deg=grid))
    if args.json:
        print(json.dumps(result))
        return
    for section, rows in result.items():
        print(f"[{section}]")
        for row in rows:
            err = row.get("nrmse")
            figures = ("" if err is None else "NRMSE % alpha {:.4f} C1 {:.3f} C2 {:.3f} "
                       "C3 {:.3f}".format(*(100 * np.array(err))))
            rest = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items()
                    if k != "nrmse"}
            print(f"  {rest} {figures}")


if __name__ == "__main__":
    main()
