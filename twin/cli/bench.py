"""``twin bench``: the ERLS twin against Exudyn on the same closed-loop work at equal accuracy.

In one run, one thread, each engine as every command runs it (its plant's default step and
settings, :func:`model_builder.engines.make_plant`):

1. **Accuracy of the commands' step, per engine and mesh.**  The first three response
   frequencies of a 1.5 s rocking run (:func:`validation.spectra.response_frequencies`, as
   ``benchmarks/erls_open_loop.py`` measures them) at each candidate step against a converged
   step (1/16 ms); the largest step within 0.5 % on all three is reported beside the step the
   commands run at, and ``meets_criterion`` says whether that one is within it.  Table 4
   features of the closed-loop step at the commands' step against the engine's reference step
   (ERLS 0.25 ms, Exudyn 0.125 ms).
2. **Speed.**  The paper's closed-loop step (1.5 s) on the commands' path, best of five runs
   each: the ERLS in the compiled loop (:mod:`twin.loop.compiled`), Exudyn in the Python loop
   with its plant's linear solver (modified Newton, one thread).  Ratios of the two engines on
   the same mesh; ``integrator`` names each engine's scheme and step.
3. **Cost against elements per link** (k, k, k), k = 1..16, at the commands' ERLS step.
4. **Lockstep tick**: controller + ``LockstepTwin.step`` + ``DivergenceMonitor.update`` on
   frames of a simulated step run (four passes, the heap frozen as in the host's paced loop);
   a histogram of the tick compute time.
5. **Memory** (peak Python allocations of a compiled run, the process's peak RSS) and the JIT
   compile time, reported apart from every timed figure.
6. **The modal ERLS twin** (:mod:`twin.cli.bench_modal`): its speed on the same step beside
   the full ERLS, its errors against it, its lockstep tick.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import time
import tracemalloc

import numpy as np

from hil.realtime import frozen_heap
from model_builder import engines
from twin.cli import bench_campaign
from twin.cli.bench_modal import modal_bench, modal_lines
from twin.cli.checks import load_checked
from twin.cli.common import EXIT_OK, Console, HelpFormatter, add_common

MESHES = ((1, 2, 2), (2, 3, 3))
CANDIDATE_STEPS_S = (1e-3, 2e-3 / 3, 5e-4, 4e-4, 2e-3 / 6, 2.5e-4)
CONVERGED_STEP_S = 6.25e-5
REFERENCE_STEP_S = {"erls": 2.5e-4, "exudyn": 1.25e-4}
FREQUENCY_TOLERANCE = 5e-3
FEATURES = ("overshoot_pct", "settling_time_s", "rise_time_s", "response_time_s")
ELEMENTS_PER_LINK = (1, 2, 4, 8, 16)
HISTOGRAM_US = (0, 25, 50, 75, 100, 150, 200, 300, 500, 1000)


def add_parser(sub) -> None:
    p = sub.add_parser("bench", formatter_class=HelpFormatter,
                       help="speed of the ERLS twin against Exudyn at equal accuracy",
                       description=__doc__.split("\n\n", 1)[1])
    add_common(p, model=False)
    p.add_argument("--quick", action="store_true",
                   help="fewer repeats and candidate steps (a smoke run, figures noisier)")
    bench_campaign.add_arguments(p)
    p.set_defaults(func=run)


def make_plant(engine: str, spec, mesh, step_s: float | None = None):
    """The commands' plant of ``engine`` (:func:`model_builder.engines.make_plant`), at
    ``step_s`` instead of its default step when one is given."""
    from model_builder.erls import ErlsPlant
    from model_builder.exudyn_model import ExudynPlant
    if step_s is None:
        return engines.make_plant(engine, spec, mesh)
    if engine == "erls":
        return ErlsPlant(spec, mesh, max_step_s=step_s)
    return ExudynPlant(spec, mesh, max_step_s=step_s)


def frequencies(engine, configuration, mesh, step_s, torque, linear) -> np.ndarray | None:
    """First three response frequencies (Hz) of the rocking run, None if it failed."""
    from twin.loop.experiments import open_loop
    from validation.spectra import response_frequencies
    plant = make_plant(engine, configuration.linkage, mesh, step_s)
    r = open_loop(plant, torque, 1.5, configuration.sampling_time_s)
    if r.status != "completed":
        return None
    return np.array(list(response_frequencies(r.t_s, r.signals[:, 1:4], linear).values()))


def step_accuracy(engine, configuration, mesh, candidates, console) -> dict:
    """Frequency error of each candidate step against the converged one, and the largest
    candidate step within :data:`FREQUENCY_TOLERANCE`."""
    from model_builder.erls import build_erls, modes
    from twin.loop.experiments import RockingTorque
    linear = modes(build_erls(configuration.linkage, mesh), 0.0)
    torque = RockingTorque(0.2, 2.0, linear.rigid_rate_1_per_s)
    ref = frequencies(engine, configuration, mesh, CONVERGED_STEP_S, torque, linear)
    errors = {}
    for h in candidates:
        f = frequencies(engine, configuration, mesh, h, torque, linear)
        errors[h] = math.inf if f is None else float(np.max(np.abs(f / ref - 1.0)))
        console.note(f"{engine} {mesh}: step {h * 1e3:.4f} ms, largest frequency error "
                     f"{100 * errors[h]:.3f} %")
    ok = [h for h in candidates if errors[h] < FREQUENCY_TOLERANCE]
    return {"largest_step_s": max(ok) if ok else CONVERGED_STEP_S,
            "converged_frequencies_hz": ref.tolist(),
            "frequency_errors": {f"{h:.6g}": e for h, e in errors.items()}}


def step_run(engine, configuration, mesh, step_s=None):
    """The paper's closed-loop step on ``engine``'s plant (the commands' one by default)."""
    from twin.loop.experiments import run_step
    return run_step(configuration, plant=make_plant(engine, configuration.linkage, mesh, step_s))


def features_change(engine, configuration, mesh) -> dict:
    """Relative change of the Table 4 features from the reference step to the commands' step."""
    from twin.loop.metrics import step_run_features
    at = vars(step_run_features(step_run(engine, configuration, mesh)))
    ref = vars(step_run_features(step_run(engine, configuration, mesh,
                                          REFERENCE_STEP_S[engine])))
    return {k: at[k] / ref[k] - 1.0 for k in FEATURES}


def best_wall_s(engine, configuration, mesh, repeats, step_s=None) -> float:
    """Best wall time (s) of ``repeats`` closed-loop step runs on the commands' plant."""
    walls = []
    for _ in range(repeats):
        r = step_run(engine, configuration, mesh, step_s)
        if r.status != "completed":
            raise RuntimeError(f"{engine} {mesh} at {step_s:g} s: {r.message}")
        walls.append(r.wall_time_s)
    return min(walls)


def fresh_lockstep(configuration, first, schedule=None):
    """A lockstep twin, divergence monitor and paper controller for one timing pass, reset on
    the frame ``first`` (a :class:`~twin.loop.discrete.TickRecord`) as the host resets them;
    ``schedule`` is a twin's gain schedule to reuse (computed when None).

    Returns
    -------
    tuple
        ``(twin, monitor, controller)``.
    """
    from controller.scheme import PaperController
    from twin.lockstep.divergence import DivergenceMonitor
    from twin.lockstep.observer import LockstepTwin
    T = configuration.sampling_time_s
    twin = LockstepTwin(configuration.linkage, configuration.signals, T, configuration.observer,
                        schedule)
    monitor = DivergenceMonitor(configuration.monitor, T)
    controller = PaperController(configuration.controller, configuration.linkage)
    twin.warm_up(first.sensed, first.torque_nm)
    twin.reset(first.sensed, first.torque_nm)
    controller.reset(first.terms.reference_sectors, first.sensed.sectors, first.sensed.c1_per_m,
                     first.sensed.c3_per_m)
    return twin, monitor, controller


def lockstep_ticks_us(configuration, n_frames: int, passes: int) -> np.ndarray:
    """Compute time (us) of controller + lockstep twin + monitor per frame of a step run, over
    ``passes`` passes through its frames, each with a fresh twin, monitor and controller."""
    from twin.loop.experiments import run_step
    frames = run_step(configuration, engine="erls", compiled=False).records[:n_frames]
    schedule = None
    out = []
    for _ in range(passes):
        twin, monitor, controller = fresh_lockstep(configuration, frames[0], schedule)
        schedule = twin.schedule
        with frozen_heap():             # as the host's paced loop runs (hil.realtime)
            for prev, rec in zip(frames, frames[1:]):
                s = rec.sensed
                t0 = time.perf_counter()
                controller.step(rec.terms.reference_sectors, s.sectors, s.alpha_rad,
                                s.c1_per_m, s.c3_per_m)
                tick = twin.step(s, prev.torque_nm, True)
                monitor.update(tick, s.c1_per_m, s.c3_per_m)
                out.append(time.perf_counter() - t0)
    return 1e6 * np.array(out)


def run(args: argparse.Namespace) -> int:
    from twin.loop.experiments import warm_up
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    console = Console(args)
    configuration = load_checked(args, console)
    if args.campaign:
        return bench_campaign.run(args, configuration, console)
    compile_s = warm_up(configuration)
    repeats = 2 if args.quick else 5
    candidates = (1e-3, 5e-4, 2.5e-4) if args.quick else CANDIDATE_STEPS_S
    duration = 1.5
    result: dict = {"compile_time_s": compile_s, "simulated_s": duration, "meshes": {},
                    "integrator": {}, "erls_x_realtime": {}, "exudyn_x_realtime": {},
                    "erls_over_exudyn": {}}
    for mesh in MESHES:
        key = ",".join(map(str, mesh))
        entry = {}
        for engine in ("erls", "exudyn"):
            integrator = make_plant(engine, configuration.linkage, mesh).integrator
            h = integrator["step_s"]
            e = entry[engine] = step_accuracy(engine, configuration, mesh,
                                              sorted({*candidates, h}, reverse=True), console)
            e["integrator"], e["step_s"] = integrator, h
            e["frequency_error"] = e["frequency_errors"][f"{h:.6g}"]
            e["meets_criterion"] = bool(e["frequency_error"] < FREQUENCY_TOLERANCE)
            e["feature_change"] = features_change(engine, configuration, mesh)
            e["wall_s"] = best_wall_s(engine, configuration, mesh, repeats)
            e["x_realtime"] = duration / e["wall_s"]
            console.note(f"{engine} {key}: step {h * 1e3:.4f} ms, "
                         f"{e['x_realtime']:.1f}x real time")
            result["integrator"].setdefault(engine, integrator)
        result["meshes"][key] = entry
        result["erls_x_realtime"][key] = entry["erls"]["x_realtime"]
        result["exudyn_x_realtime"][key] = entry["exudyn"]["x_realtime"]
        result["erls_over_exudyn"][key] = entry["exudyn"]["wall_s"] / entry["erls"]["wall_s"]
    h = result["integrator"]["erls"]["step_s"]
    scaling = {}
    for k in ELEMENTS_PER_LINK:
        wall = best_wall_s("erls", configuration, (k, k, k), max(2, repeats // 2))
        scaling[str(k)] = {"us_per_tick": 1e6 * wall / round(duration / 2e-3 + 1),
                           "x_realtime": duration / wall}
    result["cost_by_elements_per_link"] = {"step_s": h, "by_k": scaling}
    ticks = lockstep_ticks_us(configuration, 400 if args.quick else 751, 1 if args.quick else 4)
    counts, _ = np.histogram(ticks, bins=[*HISTOGRAM_US, math.inf])
    result["tick_us"] = {"p50": float(np.percentile(ticks, 50)),
                         "p99": float(np.percentile(ticks, 99)), "max": float(ticks.max()),
                         "histogram_us": {f"{lo}-{hi}": int(c) for lo, hi, c in
                                          zip(HISTOGRAM_US, [*HISTOGRAM_US[1:], "inf"], counts)}}
    result.update(modal_bench(configuration, h, repeats, lambda c: lockstep_ticks_us(
        c, 400 if args.quick else 751, 1 if args.quick else 4)))
    tracemalloc.start()
    step_run("erls", configuration, (2, 3, 3))
    result["memory"] = {"compiled_run_peak_python_mib": tracemalloc.get_traced_memory()[1] / 2**20,
                        "process_peak_rss_mib":
                            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    tracemalloc.stop()
    if args.json:
        console.emit_json(result)
    else:
        print(bench_table(result))
    return EXIT_OK


def bench_table(result: dict) -> str:
    """The human summary of :func:`run`'s result."""
    lines = [f"closed-loop step ({result['simulated_s']:g} s), each engine as the commands run "
             f"it; criterion: the first three frequencies within 0.5 % of a converged step",
             f"{'mesh':<7}{'engine':<8}{'step ms':>9}{'freq err %':>11}{'meets':>7}"
             f"{'largest ms':>11}{'Table 4 d%':>11}{'x real time':>12}"]
    for key, entry in result["meshes"].items():
        for engine in ("erls", "exudyn"):
            e = entry[engine]
            change = max(abs(v) for v in e["feature_change"].values())
            lines.append(f"{key:<7}{engine:<8}{e['step_s'] * 1e3:>9.4f}"
                         f"{100 * e['frequency_error']:>11.3f}"
                         f"{'yes' if e['meets_criterion'] else 'NO':>7}"
                         f"{e['largest_step_s'] * 1e3:>11.4f}{100 * change:>11.3f}"
                         f"{e['x_realtime']:>12.1f}")
        lines.append(f"{'':<7}ERLS / Exudyn at equal accuracy: "
                     f"{result['erls_over_exudyn'][key]:.1f}x")
    lines.append("ERLS cost by elements per link (k,k,k): " + ", ".join(
        f"{k}: {v['us_per_tick']:.0f} us/tick" for k, v in
        result["cost_by_elements_per_link"]["by_k"].items()))
    t = result["tick_us"]
    lines.append(f"lockstep tick (controller + twin + monitor): p50 {t['p50']:.0f} us, "
                 f"p99 {t['p99']:.0f} us, max {t['max']:.0f} us")
    lines += modal_lines(result)
    mem = result["memory"]
    lines.append(f"memory: compiled run {mem['compiled_run_peak_python_mib']:.1f} MiB Python "
                 f"peak, process peak RSS {mem['process_peak_rss_mib']:.0f} MiB; JIT compile "
                 f"{result['compile_time_s']:.1f} s (not in any figure)")
    return "\n".join(lines)
