"""``twin bench``'s figures of the modal ERLS twin (issue 23, items 2 and 4).

* ``erls_modal_x_realtime``: the paper's closed-loop step (1.5 s) on the modal twin of the
  spec's ERLS mesh in the compiled loop, one thread, best of the repeats, beside the full ERLS
  on the same mesh at its benchmarked step in the same run (``erls_modal_over_erls``); the
  compile time apart (``erls_modal_compile_time_s``);
* ``modal_error``: the twin against the full ERLS it is reduced from, on the same mesh at a
  converged step (6.25e-5 s), checked as the ERLS is checked against Exudyn: the first three
  modes at 0, 22.5 and 45 deg, crank free and locked (largest relative difference); the
  open-loop NRMSE of ``twin validate``'s torque step; the Table 4 features of the closed-loop
  step (largest relative difference);
* ``erls_modal_tick_us``: the lockstep path (controller + modal twin + monitor) per frame, as
  ``tick_us`` for the full twin.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from twin.loop.configuration import Configuration


REFERENCE_STEP_S = 6.25e-5
ANGLES_DEG = (0.0, 22.5, 45.0)


def modal_error(configuration: Configuration) -> dict:
    """The modal twin of the spec's mesh against the full ERLS on it (see the module)."""
    from model_builder.erls import build_erls, ErlsPlant, modes
    from model_builder.erls_modal import build_modal, modal_modes, ModalErlsPlant
    from twin.calibration.table4 import FEATURES
    from twin.loop.experiments import open_loop, run_step
    from twin.loop.metrics import step_run_features
    from validation.campaign import OpenLoopCase
    from validation.engine_response import nrmse
    spec = configuration.linkage
    full, twin = build_erls(spec), build_modal(spec, None, spec.erls_modal_modes)
    worst = max(float(np.max(np.abs(modal_modes(twin, math.radians(a), crank).frequencies_hz[:3]
                                    / modes(full, math.radians(a), crank).frequencies_hz[:3]
                                    - 1.0)))
                for a in ANGLES_DEG for crank in ("free", "locked"))
    case, T = OpenLoopCase(), configuration.sampling_time_s
    reference = open_loop(ErlsPlant(spec, max_step_s=REFERENCE_STEP_S, link_points=False),
                          case.step, case.duration_s, T, alpha0_rad=case.alpha0_rad)
    run = open_loop(ModalErlsPlant(spec, model=twin, link_points=False), case.step,
                    case.duration_s, T, alpha0_rad=case.alpha0_rad)
    features = [vars(step_run_features(run_step(configuration, plant=plant))) for plant in
                (ErlsPlant(spec, max_step_s=REFERENCE_STEP_S, link_points=False),
                 ModalErlsPlant(spec, model=twin, link_points=False))]
    return {"reference": f"full ERLS on mesh {','.join(map(str, spec.erls_mesh))} at "
                         f"{REFERENCE_STEP_S:g} s",
            "n_modes": twin.n_modes, "coordinates": twin.m, "slow": twin.n_slow,
            "scheme": twin.scheme.name, "step_s": twin.max_step_s,
            "modes_max_rel_diff": worst, "open_loop_nrmse": nrmse(run, reference),
            "table4_rel_diff": {k: features[1][k] / features[0][k] - 1.0 for k in FEATURES}}


def modal_bench(configuration: Configuration, erls_step_s: float, repeats: int,
                lockstep_ticks_us: Callable[[Configuration], np.ndarray]) -> dict:
    """The keys of the module docstring; the full ERLS runs at ``erls_step_s``, the lockstep
    ticks are timed by ``lockstep_ticks_us`` (``twin bench``'s, for either twin)."""
    from model_builder.erls import ErlsPlant
    from model_builder.erls_modal import build_modal, ModalErlsPlant
    from twin.loop.experiments import run_step, warm_up
    spec = configuration.linkage
    compile_s = warm_up(configuration, "erls-modal")
    twin = build_modal(spec, None, spec.erls_modal_modes)
    duration = 1.5
    walls = {"erls-modal": [], "erls": []}
    for _ in range(repeats):
        for engine, plant in (("erls-modal", ModalErlsPlant(spec, model=twin,
                                                            link_points=False)),
                              ("erls", ErlsPlant(spec, max_step_s=erls_step_s,
                                                 link_points=False))):
            run = run_step(configuration, plant=plant)
            if run.status != "completed":
                raise RuntimeError(f"{engine}: {run.message}")
            walls[engine].append(run.wall_time_s)
    best = {k: min(v) for k, v in walls.items()}
    modal = replace(configuration, observer=replace(configuration.observer, model="erls-modal"))
    ticks = lockstep_ticks_us(modal)
    key = ",".join(map(str, spec.erls_mesh))
    return {"erls_modal_x_realtime": {key: duration / best["erls-modal"]},
            "erls_modal_over_erls": {key: best["erls"] / best["erls-modal"]},
            "erls_modal_compile_time_s": compile_s,
            "erls_modal_tick_us": {"p50": float(np.percentile(ticks, 50)),
                                   "p99": float(np.percentile(ticks, 99)),
                                   "max": float(ticks.max())},
            "modal_error": modal_error(configuration)}


def modal_lines(result: dict) -> list[str]:
    """The human lines of :func:`modal_bench`'s keys."""
    (key, x), = result["erls_modal_x_realtime"].items()
    e, t = result["modal_error"], result["erls_modal_tick_us"]
    err = e["open_loop_nrmse"]
    table4 = max(abs(v) for v in e["table4_rel_diff"].values())
    return [f"modal ERLS twin ({e['n_modes']} modes + static shapes, {e['slow']} of "
            f"{e['coordinates']} integrated, {e['scheme']} at {e['step_s'] * 1e3:g} ms) on {key}: "
            f"{x:.0f}x real time, {result['erls_modal_over_erls'][key]:.1f}x the full ERLS",
            f"  against the {e['reference']}: modes {100 * e['modes_max_rel_diff']:.3f} %, "
            f"open-loop NRMSE alpha {100 * err['alpha']:.4f} %, C1 {100 * err['C1']:.3f} %, "
            f"C3 {100 * err['C3']:.3f} %, Table 4 {100 * table4:.3f} %",
            f"  lockstep tick with the modal twin: p50 {t['p50']:.0f} us, p99 {t['p99']:.0f} us;"
            f" JIT compile {result['erls_modal_compile_time_s']:.1f} s (not in any figure)"]
