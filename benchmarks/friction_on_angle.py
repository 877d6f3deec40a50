"""Measured, not adopted: the drive's friction refitted on the crank angle alone after the whole
fit (issue 21, item 2; the figures are in docs/calibration.md).

    .venv/bin/python benchmarks/friction_on_angle.py RESULTS.jsonl OUT.jsonl --seed S

``RESULTS.jsonl``: rigs commissioned by ``benchmarks/fault_campaign.py`` (a campaign's
``profile_campaign.jsonl`` or ``--model-error``'s ``model_error_task.jsonl``) with ``--seed S``.
Per rig, the commissioning excitation is played again unpaced (the same frames: the rig's draw
and noise seed), each channel weighted by its misfit at the stored optimum as the fit does, and
Coulomb and viscous friction are fitted again on the crank angle's residuals alone, every other
number held at its stored estimate.  Their uncertainty is the angle's own and the held numbers'
propagated: with ``J_z`` and ``J_h`` the angle rows' sensitivities to the friction and to the
held numbers,

    cov(z) = s_a^2 (J_z^T J_z)^-1 + G cov(h) G^T,   G = -(J_z^T J_z)^-1 J_z^T J_h,

``cov(h)`` from the whole weighted problem.  ``OUT.jsonl`` is ``RESULTS.jsonl`` with the
friction's ``estimate`` and ``std_statistical`` replaced (the whole fit's kept beside them), so
``benchmarks/calibration_coverage.py`` scores it as it scores the whole fit.  Resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from hil.emulated_rig import EmulatedRig
from hil.rig_profile import load_rig_profile
from twin.calibration.commission import commissioning_reference
from twin.calibration.evaluate import n_nuisance, residual_vector, row_labels
from twin.calibration.fit import channel_scales
from twin.calibration.logs import LoadedLog
from twin.calibration.parameters import DEFAULT_PARAMETERS, bounds_of, interior_start
from twin.calibration.session import prepare_loaded
from twin.logs.unpaced import unpaced_frames
from twin.loop.configuration import load_configuration
from validation.fault_campaign import draw_rig

FRICTION_PATHS = ("motor.coulomb_friction_nm", "motor.viscous_friction_nm_s_per_rad")


def refit_on_angle(problem, x: np.ndarray, fitted: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """The friction refitted on the angle rows from ``x``: every coordinate, and the friction's
    s.d. in x with the held numbers' part and without it (NaN elsewhere)."""
    _, channels = row_labels(problem.data)
    angle = channels == 0
    friction = fitted & np.array([p.path in FRICTION_PATHS for p in problem.parameters])
    held = fitted & ~friction
    weights = 1.0 / channel_scales(residual_vector(problem, x), channels)[channels]
    steps = np.array([p.step for p in problem.parameters])

    def residuals(point):
        return weights * residual_vector(problem, point)

    def jacobian(point, columns):
        r0 = residuals(point)
        J = np.zeros((r0.size, point.size))
        for i in np.flatnonzero(columns):
            shifted = point.copy()
            shifted[i] += steps[i]
            J[:, i] = (residuals(shifted) - r0) / steps[i]
        return J

    def at(z):
        out = x.copy()
        out[friction] = z
        return out

    lo, hi = bounds_of(problem.parameters)
    box = (lo[friction], hi[friction])
    found = least_squares(lambda z: residuals(at(z))[angle], interior_start(x[friction], box),
                          jac=lambda z: jacobian(at(z), friction)[angle][:, friction],
                          bounds=box, method="trf", x_scale=1.0, ftol=1e-8, xtol=1e-8,
                          max_nfev=20)
    x_new = at(found.x)
    J, r = jacobian(x_new, fitted), residuals(x_new)
    Jz, Jh = J[angle][:, friction], J[angle][:, held]
    normal = np.linalg.inv(Jz.T @ Jz)
    cov_angle = float(r[angle] @ r[angle]) / max(1, int(angle.sum()) - int(friction.sum())) \
        * normal
    s2 = float(r @ r) / max(1, r.size - n_nuisance(problem) - int(fitted.sum()))
    cov_fitted = s2 * np.linalg.inv(J[:, fitted].T @ J[:, fitted])
    keep = held[fitted]
    G = -normal @ Jz.T @ Jh
    cov = cov_angle + G @ cov_fitted[np.ix_(keep, keep)] @ G.T
    std, std_angle = np.full(x.size, np.nan), np.full(x.size, np.nan)
    std[friction] = np.sqrt(np.diag(cov))
    std_angle[friction] = np.sqrt(np.diag(cov_angle))
    return x_new, std, std_angle


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--commission", type=float, default=20.0, help="excitation per rig (s)")
    args = p.parse_args()
    done = ({json.loads(line)["index"] for line in args.out.read_text().splitlines()}
            if args.out.exists() else set())
    configuration, base = load_configuration(), load_rig_profile()
    for line in args.results.read_text(encoding="utf-8").splitlines():
        result = json.loads(line)
        if result["index"] in done:
            continue
        t0 = time.process_time()
        drawn = draw_rig(np.random.default_rng([args.seed, result["index"]]), base,
                         configuration.linkage, result["index"])
        rig = EmulatedRig(configuration.linkage, drawn.profile, configuration.signals,
                          seed=drawn.profile.seed)
        frames = unpaced_frames(configuration, rig, commissioning_reference(
            configuration.linkage, args.commission), args.commission)
        problem = prepare_loaded([LoadedLog("<commissioning, unpaced>", tuple(frames),
                                            configuration, configuration.sampling_time_s, 1)],
                                 configuration, DEFAULT_PARAMETERS).problem
        stored = {e["path"]: e for e in result["calibration"]}
        x = np.array([q.x_of(stored[q.path]["estimate"]) if stored[q.path]["fitted"] else 0.0
                      for q in problem.parameters])
        fitted = np.array([stored[q.path]["fitted"] for q in problem.parameters])
        x_new, std, std_angle = refit_on_angle(problem, x, fitted)
        for i, q in enumerate(problem.parameters):
            if np.isfinite(std[i]):
                e = stored[q.path]
                e.update(estimate_whole_fit=e["estimate"],
                         std_statistical_whole_fit=e["std_statistical"],
                         estimate=q.value(x_new[i]), std_statistical=float(std[i] * q.scale),
                         std_angle_only=float(std_angle[i] * q.scale))
        result["friction_on_angle_cpu_s"] = time.process_time() - t0
        with args.out.open("a", encoding="utf-8") as f:
            f.write(json.dumps(result) + "\n")
        v = stored["motor.viscous_friction_nm_s_per_rad"]
        print(f"rig {result['index']}: viscous {v['estimate']:.3g} (whole fit "
              f"{v['estimate_whole_fit']:.3g}, truth {v['truth']:.3g})", file=sys.stderr,
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
