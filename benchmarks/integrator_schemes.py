"""Integrators for one step per 2 ms tick (issue 23 item 1): period error and damping per mode.

Every mode of the ERLS model linearised about the rest pose (``statics.linearized``: Mhat, C,
Klin of eq. (23), crank free) has an eigenvalue lambda = -zeta omega + i omega_d of the
first-order system.  A one-step method advances that mode by its amplification factor: R(lambda h)
for a Runge-Kutta method of Butcher tableau (A, b), R(z) = 1 + z b^T (I - z A)^-1 1; the
principal eigenvalue of the 4x4 step map of the generalized-alpha method (the form of
:mod:`model_builder.erls.integrator`: algorithmic and true accelerations) on the modal equation
x'' + 2 zeta omega x' + omega^2 x = 0.  The numerical frequency arg(R) / h against omega_d is the
period error the issue's 0.5 % criterion bounds; |R| per step against exp(-zeta omega h) is the
numerical damping (an axial mode must be damped: |R| well below 1).

This is exact for the linearised model; it does not measure the nonlinear closed loop (Table 4
features) nor the cost per tick, which need each scheme in the compiled step.  Schemes:
generalized-alpha (rho_inf = 0.9, the plant's), Radau IIA with 2 stages (order 3) and 3 stages
(order 5), and the 3-stage L-stable SDIRK of order 3 (Alexander 1977), all stiffly accurate.

Run: ``.venv/bin/python benchmarks/integrator_schemes.py [--json]``
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from model_builder.erls import build_erls, linearized, static_equilibrium
from model_builder.erls.integrator import DEFAULT_RHO_INF, gen_alpha_coefficients
from model_builder.erls.plant import DEFAULT_STEP_S
from twin.loop.configuration import load_configuration

MESHES = ((1, 2, 2), (2, 3, 3))
STEPS_S = (2e-3, 1e-3, 5e-4)
FREQUENCY_TOLERANCE = 5e-3
_SQ6 = math.sqrt(6.0)
_G = 0.4358665215084590     # the SDIRK's diagonal: the root of 6 g^3 - 18 g^2 + 9 g - 1 in (1/6, 1/2)
RUNGE_KUTTA = {
    "radau-iia-2": (np.array([[5 / 12, -1 / 12], [3 / 4, 1 / 4]]), np.array([3 / 4, 1 / 4])),
    "radau-iia-3": (np.array([[(88 - 7 * _SQ6) / 360, (296 - 169 * _SQ6) / 1800,
                               (-2 + 3 * _SQ6) / 225],
                              [(296 + 169 * _SQ6) / 1800, (88 + 7 * _SQ6) / 360,
                               (-2 - 3 * _SQ6) / 225],
                              [(16 - _SQ6) / 36, (16 + _SQ6) / 36, 1 / 9]]),
                    np.array([(16 - _SQ6) / 36, (16 + _SQ6) / 36, 1 / 9])),
    "sdirk-3": (np.array([[_G, 0.0, 0.0], [(1 - _G) / 2, _G, 0.0],
                          [-1.5 * _G**2 + 4 * _G - 0.25, 1.5 * _G**2 - 5 * _G + 1.25, _G]]),
                np.array([-1.5 * _G**2 + 4 * _G - 0.25, 1.5 * _G**2 - 5 * _G + 1.25, _G])),
}


def runge_kutta_factor(tableau: tuple[np.ndarray, np.ndarray], z: complex) -> complex:
    """R(z) = 1 + z b^T (I - z A)^-1 1 of the Butcher tableau (A, b)."""
    a, b = tableau
    return complex(1.0 + z * b @ np.linalg.solve(np.eye(b.size) - z * a, np.ones(b.size)))


def gen_alpha_factor(rho_inf: float, omega: float, zeta: float, h: float) -> complex:
    """Principal eigenvalue of one generalized-alpha step on x'' + 2 zeta omega x' + omega^2 x
    = 0 (state x, v, algorithmic and true acceleration; equilibrium at the step's end)."""
    am, af, gam, bet = gen_alpha_coefficients(rho_inf)
    step = np.empty((4, 4))
    for j, state in enumerate(np.eye(4)):
        x, v, acc, xdd = state
        # x1 = px + cx xdd1, v1 = pv + cv xdd1 with acc1 = ((1-af) xdd1 + af xdd - am acc)/(1-am).
        acc0 = (af * xdd - am * acc) / (1 - am)
        ka = (1 - af) / (1 - am)
        px = x + h * v + h * h * ((0.5 - bet) * acc + bet * acc0)
        pv = v + h * ((1 - gam) * acc + gam * acc0)
        cx, cv = h * h * bet * ka, h * gam * ka
        xdd1 = -(omega**2 * px + 2 * zeta * omega * pv) / (1 + omega**2 * cx
                                                           + 2 * zeta * omega * cv)
        acc1 = acc0 + ka * xdd1
        step[:, j] = (px + cx * xdd1, pv + cv * xdd1, acc1, xdd1)
    eig = np.linalg.eigvals(step)
    eig = eig[np.imag(eig) > 0] if np.any(np.imag(eig) > 0) else eig
    return complex(eig[np.argmax(np.abs(eig))])


def mode_eigenvalues(spec, mesh) -> np.ndarray:
    """Eigenvalues (1/s) of the oscillating modes of eq. (23) linearised at rest, crank free,
    with positive imaginary part, by frequency."""
    model = build_erls(spec, mesh)
    Mhat, C, K = linearized(model, static_equilibrium(model, 0.0))
    n = Mhat.shape[0]
    minv = np.linalg.inv(Mhat)
    first_order = np.block([[np.zeros((n, n)), np.eye(n)], [-minv @ K, -minv @ C]])
    lam = np.linalg.eigvals(first_order)
    lam = lam[np.imag(lam) > 1e-6]
    return lam[np.argsort(np.imag(lam))]


def scheme_figures(lam: np.ndarray, h: float) -> dict:
    """Per scheme: the period error of the first three modes and |R| of the stiffest one."""
    out = {}
    schemes = {"generalized-alpha": None, **RUNGE_KUTTA}
    for name, tableau in schemes.items():
        errors, radius = [], []
        for z in lam:
            omega, omega_d = abs(z), z.imag
            zeta = -z.real / omega
            r = (gen_alpha_factor(DEFAULT_RHO_INF, omega, zeta, h) if tableau is None
                 else runge_kutta_factor(tableau, z * h))
            errors.append(math.atan2(r.imag, r.real) / (omega_d * h) - 1.0)
            radius.append(abs(r))
        out[name] = {"frequency_error": [float(e) for e in errors[:3]],
                     "max_abs_frequency_error": float(max(abs(e) for e in errors[:3])),
                     "stiffest_mode_hz": float(lam[-1].imag / (2 * math.pi)),
                     "stiffest_mode_radius": float(radius[-1]),
                     "meets_criterion": bool(max(abs(e) for e in errors[:3])
                                             < FREQUENCY_TOLERANCE)}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    spec = load_configuration().linkage
    result = {"plant_step_s": DEFAULT_STEP_S, "meshes": {}}
    for mesh in MESHES:
        lam = mode_eigenvalues(spec, mesh)
        key = ",".join(map(str, mesh))
        result["meshes"][key] = {
            "first_modes_hz": [float(z.imag / (2 * math.pi)) for z in lam[:3]],
            "steps": {f"{h:g}": scheme_figures(lam, h) for h in STEPS_S}}
    if args.json:
        print(json.dumps(result))
        return
    for key, entry in result["meshes"].items():
        print(f"mesh {key}: modes {', '.join(f'{f:.2f}' for f in entry['first_modes_hz'])} Hz")
        for h, schemes in entry["steps"].items():
            for name, s in schemes.items():
                print(f"  h {float(h) * 1e3:4.1f} ms {name:<18} period error "
                      f"{', '.join(f'{100 * e:+.3f}' for e in s['frequency_error'])} %   "
                      f"|R| at {s['stiffest_mode_hz']:.0f} Hz: {s['stiffest_mode_radius']:.3f}")


if __name__ == "__main__":
    main()
