"""The fault campaign: rigs drawn from the physical spread, each with every fault of the README at
random times and sizes, the lockstep twin's monitor scored on the uncalibrated and on the
commissioned spec (issue 21; ``benchmarks/fault_campaign.py``, ``twin bench --campaign``).

Per drawn rig (:func:`draw_rig`: every link's EJ within +-5 % of the spec's, the lumped masses
within +-3 %, Coulomb friction 0.005-0.05 N m, viscous 0-5e-4 N m s/rad, gauge noise 0.7-1.5
times the default profile's; the base spec the host's), :func:`profile_campaign` plays, unpaced
in this process (:func:`twin.logs.unpaced.unpaced_frames`, the path of the replay's rerun):

1. the commissioning excitation, calibrated as ``twin commission`` does (the calibration's
   errors against the drawn truth, in units of the reported standard deviation);
2. a nominal run of the lockstep reference, and one run per fault kind with that fault and the
   next kind's (two per run, one of them during a move, at random times after the mismatch
   window, at random sizes from :data:`SIZES`);
3. every run's frames through the lockstep twin and its monitor on the base spec and on the
   commissioned one (:func:`twin.logs.replay.rerun`), scored by :func:`score_run`.

:func:`summarise` makes the tables: per fault kind the share flagged within 1 s with the right
cause, place and channel, the latency p50 / p95, the false alarms per hour of nominal running,
the model-mismatch reports, the calibration's errors.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hil.emulated_rig import EmulatedRig
from hil.faults import parse_faults
from hil.rig_profile import RigProfile
from twin.calibration.commission import commissioning_reference
from twin.calibration.fit import fit, serial_evaluator
from twin.calibration.logs import LoadedLog
from twin.calibration.parameters import DEFAULT_PARAMETERS
from twin.calibration.session import finish, prepare_loaded
from twin.logs.replay import rerun
from twin.logs.unpaced import unpaced_frames
from twin.loop.configuration import Configuration
from twin.loop.experiments import LOCKSTEP_REFERENCE
from twin.studies.document import configuration_from_text
from validation.model_form import leave_one_out

FAULT_KINDS = ("gauge-bias", "encoder-glitch", "torque-gain", "follower-stiffness", "tip-mass")
"""The README's faults (its network faults are not divergences: they raise nothing)."""
EXPECTED = {"gauge-bias": (None, "sensor", None), "encoder-glitch": (("alpha",), "sensor",
                                                                     "encoder"),
            "torque-gain": (("torque",), "actuator", "drive"),
            "follower-stiffness": (("C3",), "stiffness", "follower"),
            "tip-mass": (("C1", "torque", "alpha"), "load", "tip")}
"""Per kind: the channels, cause and place the first event must name (a gauge bias: its gauge)."""
MOTION_REVEALED = ("follower-stiffness", "tip-mass")
"""Faults a resting crank may hide: scored from the first move after an onset at rest if not
flagged before it."""
SIZES = {"gauge-bias": (0.01, 0.03), "encoder-glitch": (20, 200), "torque-gain": (0.10, 0.25),
         "follower-stiffness": (0.05, 0.15), "tip-mass": (0.02, 0.06)}
"""Magnitudes drawn uniformly, either sign: gauge bias (1/m; the README's 0.02 and the issue's
0.012 inside), encoder miscount (sectors), torque gain and stiffness change (relative), tip
mass (kg, added or taken off the bearing's 71.3 g)."""
DEADLINE_S = 1.0
FIRST_ONSET_S = 3.2
"""No fault before this (s): after the mismatch window (2.8 s), what is there from the start
is the twin's model, not a fault."""
MOVE_S = 0.4
"""A fault within this long after a reference change is during a move (s)."""
FRICTION_NAMED_NM = 0.03
"""A Coulomb friction this far off the spec is one the mismatch report must name: half the
torque threshold (:func:`twin.lockstep.baseline.mismatches`)."""
SPREAD = {"ej": 0.05, "mass": 0.03, "coulomb_nm": (0.005, 0.05),
          "viscous_nm_s_per_rad": (0.0, 5e-4), "noise": (0.7, 1.5)}


@dataclass(frozen=True)
class DrawnRig:
    """A rig drawn from the spread: its profile and the truth of the calibrated numbers."""

    index: int
    profile: RigProfile
    truth: dict


@dataclass(frozen=True)
class FaultDraw:
    """One fault of a run: its kind, its text (``name=value@t``), onset, and whether a move."""

    kind: str
    text: str
    at_s: float
    during_move: bool


def draw_rig(rng: np.random.Generator, base: RigProfile, spec, index: int) -> DrawnRig:
    """A rig of the physical spread around ``spec`` (see the module), on ``base``'s plant."""
    ej = rng.uniform(1.0 - SPREAD["ej"], 1.0 + SPREAD["ej"], 3)
    dm = rng.uniform(-SPREAD["mass"], SPREAD["mass"], 2) * np.array([spec.mass_b_kg,
                                                                     spec.mass_c_kg])
    noise = rng.uniform(*SPREAD["noise"]) * np.array(base.gauge_noise_per_m)
    profile = replace(base, name=f"drawn-{index}", ej_scales=tuple(float(v) for v in ej),
                      mass_b_delta_kg=float(dm[0]), mass_c_delta_kg=float(dm[1]),
                      coulomb_friction_nm=float(rng.uniform(*SPREAD["coulomb_nm"])),
                      viscous_friction_nm_s_per_rad=float(rng.uniform(
                          *SPREAD["viscous_nm_s_per_rad"])),
                      gauge_noise_per_m=tuple(float(v) for v in noise),
                      seed=int(rng.integers(2**31)))
    truth = {f"links.{link.name}.flexural_stiffness_nm2": link.flexural_stiffness_nm2 * s
             for link, s in zip(spec.links, profile.ej_scales)}
    truth.update({"joints.mass_b_kg": spec.mass_b_kg + profile.mass_b_delta_kg,
                  "joints.mass_c_kg": spec.mass_c_kg + profile.mass_c_delta_kg,
                  "motor.coulomb_friction_nm": profile.coulomb_friction_nm,
                  "motor.viscous_friction_nm_s_per_rad": profile.viscous_friction_nm_s_per_rad,
                  "damping.stiffness_proportional_s": spec.rayleigh_stiffness_s})
    return DrawnRig(index, profile, truth)


def fault_text(kind: str, rng: np.random.Generator) -> str:
    """A fault of ``kind`` at a size drawn from :data:`SIZES` (either sign), without its time."""
    lo, hi = SIZES[kind]
    sign = rng.choice((-1.0, 1.0))
    size = rng.uniform(lo, hi)
    if kind == "gauge-bias":
        return f"gauge-bias=C{rng.choice((1, 3))}:{sign * size:+.4f}"
    if kind == "encoder-glitch":
        return f"encoder-glitch={int(sign * round(size)):+d}"
    if kind == "tip-mass":
        return f"tip-mass={sign * size:+.4f}kg"
    prefix = "torque-gain" if kind == "torque-gain" else "follower-stiffness"
    return f"{prefix}={100 * sign * size:+.1f}%"


def moves_of(reference, duration_s: float, tick_s: float) -> list[float]:
    """The times (s) the reference changes."""
    t = np.arange(0.0, duration_s, tick_s)
    r = np.array([reference(x) for x in t])
    return [float(t[i]) for i in np.flatnonzero(np.diff(r) != 0.0) + 1]


def draw_faults(rng: np.random.Generator, kinds: tuple[str, str], moves: list[float]
                ) -> tuple[FaultDraw, FaultDraw]:
    """Two faults, one during a move (within :data:`MOVE_S` of a reference change), one at rest
    (from 0.6 s after a move to 50 ms before the next), the first at least
    :data:`FIRST_ONSET_S` into the run, the second at least 1.2 s after the first."""
    moving = int(rng.integers(2))
    earliest = FIRST_ONSET_S + rng.uniform(0.0, 1.0)
    out = []
    for i, kind in enumerate(kinds):
        if i == moving:
            move = next(m for m in moves if m >= earliest)
            t = move + rng.uniform(0.0, MOVE_S)
        else:
            start, end = next((max(a + 0.6, earliest), b - 0.05) for a, b in
                              zip(moves, moves[1:]) if b - 0.05 > max(a + 0.6, earliest))
            t = rng.uniform(start, min(end, start + 1.0))
        out.append(FaultDraw(kind, f"{fault_text(kind, rng)}@{t:.3f}", round(t, 3),
                             i == moving))
        earliest = t + 1.2
    return tuple(out)


@dataclass(frozen=True)
class FaultScore:
    """How the monitor did on one fault."""

    kind: str
    text: str
    during_move: bool
    flagged: bool
    right: bool
    latency_s: float
    from_move: bool
    first: str


def score_run(events, faults: tuple[FaultDraw, ...], moves: list[float], end_s: float
              ) -> tuple[list[FaultScore], int, float]:
    """Score one run's events: each fault's (see :class:`FaultScore`), and the false alarms
    (events other than a model-mismatch) before the first fault with the nominal time they
    fell in (s, from the mismatch window's end)."""
    faults = sorted(faults, key=lambda f: f.at_s)
    scores = []
    for i, fault in enumerate(faults):
        until = faults[i + 1].at_s if i + 1 < len(faults) else end_s
        found = [e for e in events if fault.at_s - 1e-9 <= e.t < until
                 and e.kind != "model-mismatch"]
        if not found:
            scores.append(FaultScore(fault.kind, fault.text, fault.during_move, False, False,
                                     math.nan, False, "-"))
            continue
        first = found[0]
        channels, cause, where = EXPECTED[fault.kind]
        if fault.kind == "gauge-bias":
            gauge = fault.text.split("=")[1][:2]
            channels, where = (gauge,), gauge
        right = (first.cause == cause and first.where == where
                 and (channels is None or first.channel in channels))
        reveal, from_move = fault.at_s, False
        if fault.kind in MOTION_REVEALED and not fault.during_move:
            move = next((m for m in moves if m > fault.at_s), math.inf)
            if first.t > move:
                reveal, from_move = move, True
        latency = first.t - reveal
        scores.append(FaultScore(fault.kind, fault.text, fault.during_move,
                                 latency <= DEADLINE_S, right, latency, from_move,
                                 f"{first.kind} {first.cause} ({first.where}) on {first.channel}"))
    start = faults[0].at_s if faults else end_s
    false = [e for e in events if e.kind != "model-mismatch" and e.t < start]
    return scores, len(false), start


def _events(frames, configuration: Configuration):
    return rerun(frames, configuration).events


def calibration_errors(summary: dict, truth: dict) -> list[dict]:
    """Per parameter of a calibration's report: estimate against the truth, relative and in
    units of the reported standard deviation."""
    out = []
    for p in summary["parameters"]:
        true = truth.get(p["path"])
        if true is None:
            continue
        error = p["estimate"] - true
        out.append({"name": p["name"], "path": p["path"], "fitted": p["fitted"], "truth": true,
                    "estimate": p["estimate"], "std": p["std"],
                    "std_statistical": p["std_statistical"],
                    "relative_error": error / true if true else math.nan,
                    "error_in_std": error / p["std"] if p["fitted"] and p["std"] > 0
                    else math.nan,
                    "not_observable": p.get("not_observable", False)})
    return out


def commission_unpaced(configuration: Configuration, profile: RigProfile, duration_s: float,
                       seed: int) -> tuple[str, dict]:
    """``twin commission``'s excitation and calibration on a rig played unpaced: the
    calibrated spec's text and the calibration's report."""
    reference = commissioning_reference(configuration.linkage, duration_s)
    rig = EmulatedRig(configuration.linkage, profile, configuration.signals, seed=seed)
    frames = unpaced_frames(configuration, rig, reference, duration_s)
    log = LoadedLog("<commissioning, unpaced>", tuple(frames), configuration,
                    configuration.sampling_time_s, 1)
    prepared = prepare_loaded([log], configuration, DEFAULT_PARAMETERS)
    result = fit(prepared.problem, serial_evaluator())
    return finish(prepared, result, "twin commission")


def model_error_task(configuration: Configuration, base: RigProfile, index: int, seed: int,
                     commission_s: float = 20.0) -> dict:
    """One rig of the model-form measurement: drawn (another seed than the campaign's),
    commissioned unpaced, its estimates against the truth."""
    rng = np.random.default_rng([seed, index])
    drawn = draw_rig(rng, base, configuration.linkage, index)
    _, report = commission_unpaced(configuration, drawn.profile, commission_s,
                                   drawn.profile.seed)
    return {"index": index, "calibration": calibration_errors(report, drawn.truth)}


@dataclass(frozen=True, eq=False)
class PlayedRig:
    """What a drawn rig did, kept for scoring (again, after a change of the monitor): its
    profile and truth, the commissioned spec and its calibration's report, and each run's
    faults and frames."""

    index: int
    drawn: DrawnRig
    commissioned_text: str
    report: dict
    runs: tuple[tuple[str, tuple[FaultDraw, ...], float, tuple], ...]


def play_rig(configuration: Configuration, base: RigProfile, index: int, seed: int,
             nominal_s: float = 60.0, commission_s: float = 20.0) -> PlayedRig:
    """The expensive part of a rig's campaign: drawn, commissioned, its runs played unpaced
    (a nominal run of ``nominal_s``, one run per fault kind with it and the next kind's)."""
    rng = np.random.default_rng([seed, index])
    drawn = draw_rig(rng, base, configuration.linkage, index)
    text, report = commission_unpaced(configuration, drawn.profile, commission_s,
                                      drawn.profile.seed)
    moves = moves_of(LOCKSTEP_REFERENCE, nominal_s + 10.0, configuration.sampling_time_s)
    runs = []
    for j, kind in enumerate(("nominal",) + FAULT_KINDS):
        faults: tuple[FaultDraw, ...] = ()
        duration = nominal_s
        if kind != "nominal":
            faults = draw_faults(rng, (kind, FAULT_KINDS[j % len(FAULT_KINDS)]), moves)
            duration = max(f.at_s for f in faults) + 3.2
        rig = EmulatedRig(configuration.linkage, drawn.profile, configuration.signals,
                          faults=parse_faults([f.text for f in faults]),
                          seed=int(rng.integers(2**31)))
        frames = unpaced_frames(configuration, rig, LOCKSTEP_REFERENCE, duration)
        runs.append((kind, faults, duration, tuple(frames)))
    return PlayedRig(index, drawn, text, report, tuple(runs))


def score_rig(configuration: Configuration, played: PlayedRig) -> dict:
    """Every run of a played rig through the twin and its monitor on the base spec and the
    commissioned one, scored (:func:`score_run`); a JSON-ready dict."""
    specs = {"uncalibrated": configuration, "commissioned": configuration_from_text(
        played.commissioned_text, f"commissioned drawn-{played.index}")}
    moves = moves_of(LOCKSTEP_REFERENCE, max(d for _, _, d, _ in played.runs) + 10.0,
                     configuration.sampling_time_s)
    out = {"index": played.index, "profile": _profile_dict(played.drawn.profile),
           "truth": played.drawn.truth,
           "calibration": calibration_errors(played.report, played.drawn.truth),
           "birge_ratio": played.report["identifiability"]["after"]["birge_ratio"], "runs": []}
    for name, faults, duration, frames in played.runs:
        for spec_name, spec_configuration in specs.items():
            events = _events(frames, spec_configuration)
            scores, n_false, nominal_end = score_run(events, faults, moves, duration)
            out["runs"].append({
                "run": name, "spec": spec_name, "duration_s": duration,
                "faults": [vars(s) for s in scores], "false_alarms": n_false,
                "nominal_s": max(0.0, nominal_end - configuration.monitor.mismatch_s),
                "mismatch": [e.as_dict() for e in events if e.kind == "model-mismatch"],
                "events": [e.summary for e in events]})
    return out


def profile_campaign(configuration: Configuration, base: RigProfile, index: int, seed: int,
                     nominal_s: float = 60.0, commission_s: float = 20.0,
                     keep: str | None = None) -> dict:
    """Everything the campaign does with one drawn rig (see the module): :func:`play_rig`,
    then :func:`score_rig`; ``keep``: a folder where the played rig is pickled
    (``rig-INDEX.pickle``) for scoring again."""
    played = play_rig(configuration, base, index, seed, nominal_s, commission_s)
    if keep is not None:
        _kept_rig(keep, index).write_bytes(pickle.dumps(played))
    return score_rig(configuration, played)


def nominal_task(configuration: Configuration, base: RigProfile, index: int, seed: int,
                 nominal_s: float, keep: str) -> dict:
    """False alarms on a long nominal run of a campaign's rig: rig ``index`` of ``seed``
    (its draw, and its commissioned spec from ``keep/rig-INDEX.pickle``, which
    :func:`profile_campaign` left) plays ``nominal_s`` of the lockstep reference unpaced with
    noise of a seed of its own; the frames go through the twin and its monitor on the base and
    on the commissioned spec.  Every event other than the model-mismatch report is a false
    alarm; the nominal time counts from the mismatch window's end."""
    played: PlayedRig = pickle.loads(_kept_rig(keep, index).read_bytes())
    drawn = draw_rig(np.random.default_rng([seed, index]), base, configuration.linkage, index)
    rig = EmulatedRig(configuration.linkage, drawn.profile, configuration.signals,
                      seed=int(np.random.default_rng([seed, index, 11]).integers(2**31)))
    frames = unpaced_frames(configuration, rig, LOCKSTEP_REFERENCE, nominal_s)
    specs = {"uncalibrated": configuration, "commissioned": configuration_from_text(
        played.commissioned_text, f"commissioned drawn-{index}")}
    out = {"index": index, "duration_s": nominal_s, "specs": {}}
    for name, spec_configuration in specs.items():
        events = _events(frames, spec_configuration)
        out["specs"][name] = {
            "nominal_s": max(0.0, nominal_s - configuration.monitor.mismatch_s),
            "false_alarms": [e.summary for e in events if e.kind != "model-mismatch"],
            "mismatch": [e.summary for e in events if e.kind == "model-mismatch"]}
    return out


def false_alarm_summary(results: list[dict]) -> dict:
    """Per spec, the hours of long nominal running (:func:`nominal_task`) and the false alarms
    in them."""
    out = {"rigs": len(results), "specs": {}}
    for spec in ("uncalibrated", "commissioned"):
        hours = sum(r["specs"][spec]["nominal_s"] for r in results) / 3600.0
        alarms = [f"rig {r['index']}: {a}" for r in results for a in r["specs"][spec]
                  ["false_alarms"]]
        out["specs"][spec] = {"nominal_hours": hours, "false_alarms": len(alarms),
                              "false_alarms_per_hour": len(alarms) / hours if hours
                              else math.nan, "alarms": alarms}
    return out


def _kept_rig(keep: str, index: int) -> Path:
    """Where :func:`profile_campaign` keeps played rig ``index`` in the folder ``keep``."""
    return Path(keep) / f"rig-{index}.pickle"


def _profile_dict(profile: RigProfile) -> dict:
    return {"ej_scales": list(profile.ej_scales), "mass_b_delta_kg": profile.mass_b_delta_kg,
            "mass_c_delta_kg": profile.mass_c_delta_kg,
            "coulomb_friction_nm": profile.coulomb_friction_nm,
            "viscous_friction_nm_s_per_rad": profile.viscous_friction_nm_s_per_rad,
            "gauge_noise_per_m": list(profile.gauge_noise_per_m), "seed": profile.seed}


# --- the campaign over drawn rigs ---------------------------------------------------------------

def stored_campaign(folder, task, n_profiles: int, seed: int, client, *args,
                    progress=print, stop=lambda: False, extra: tuple[int, ...] = ()
                    ) -> list[dict]:
    """``task(configuration..., index, seed, ...)`` for rigs 0 .. ``n_profiles`` - 1 and the
    rigs ``extra`` on ``client``'s cluster (``task(*args[:2], index, seed, *args[2:])``), each
    result appended to ``folder/<task>.jsonl`` as it finishes: a stopped campaign resumes with
    the rigs it had (same seed).  Returns every result in rig order."""
    import json

    from distributed import as_completed

    from twin.loop.jsonio import dumps

    store = folder / f"{task.__name__}.jsonl"
    done = {}
    if store.exists():
        for line in store.read_text(encoding="utf-8").splitlines():
            result = json.loads(line)
            if result.get("seed") == seed:
                done[result["index"]] = result
    wanted = sorted(set(range(n_profiles)) | set(extra))
    todo = [i for i in wanted if i not in done]
    futures = [client.submit(task, *args[:2], i, seed, *args[2:], pure=False) for i in todo]
    try:
        for future in as_completed(futures):
            result = future.result()
            result["seed"] = seed
            with store.open("a", encoding="utf-8") as f:
                f.write(dumps(result) + "\n")
            done[result["index"]] = result
            progress(f"rig {result['index']} done ({len(done)} of {len(wanted)})")
            if stop():
                break
    finally:
        client.cancel([f for f in futures if not f.done()])
    return [done[i] for i in sorted(done)]


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def summarise(results: list[dict]) -> dict:
    """The campaign's figures per spec (``uncalibrated``, ``commissioned``): per fault kind the
    faults, the share flagged within 1 s, the share flagged within 1 s with the right cause,
    place and channel, latency p50 / p95 of those flagged; false alarms per hour of nominal
    running; model-mismatch reports; and the calibration's errors per parameter."""
    out: dict = {"profiles": len(results), "specs": {}}
    for spec in ("uncalibrated", "commissioned"):
        runs = [r for res in results for r in res["runs"] if r["spec"] == spec]
        kinds = {}
        for kind in FAULT_KINDS:
            scores = [f for r in runs for f in r["faults"] if f["kind"] == kind]
            flagged = [f for f in scores if f["flagged"]]
            right = [f for f in flagged if f["right"]]
            latencies = [f["latency_s"] for f in right]
            kinds[kind] = {
                "faults": len(scores), "during_move": sum(f["during_move"] for f in scores),
                "flagged_within_1s": len(flagged) / max(1, len(scores)),
                "right_within_1s": len(right) / max(1, len(scores)),
                "latency_p50_s": _percentile(latencies, 50),
                "latency_p95_s": _percentile(latencies, 95),
                "from_move": sum(f["from_move"] for f in right),
                "misses": [f"{f['text']}: {f['first']}" for f in scores
                           if not (f["flagged"] and f["right"])]}
        hours = sum(r["nominal_s"] for r in runs) / 3600.0
        false = sum(r["false_alarms"] for r in runs)
        mismatch_runs = [len(r["mismatch"]) for r in runs]
        named = []
        for res in results:
            truth = {"crank": res["profile"]["ej_scales"][0] - 1.0,
                     "follower": res["profile"]["ej_scales"][2] - 1.0}
            dominant = max(truth, key=lambda k: abs(truth[k]))
            for r in res["runs"]:
                if r["spec"] == spec and abs(truth[dominant]) >= 0.03 and r["mismatch"]:
                    named.append(r["mismatch"][0]["where"] == dominant)
        friction = []
        for res in results:
            spec_nm = 0.0 if spec == "uncalibrated" else next(
                (e["estimate"] for e in res["calibration"]
                 if e["path"] == "motor.coulomb_friction_nm"), 0.0)
            if abs(res["truth"]["motor.coulomb_friction_nm"] - spec_nm) >= FRICTION_NAMED_NM:
                friction += [any("coulomb_friction_nm_change" in m["estimate"]
                                 for m in r["mismatch"])
                             for r in res["runs"] if r["spec"] == spec]
        names: dict[str, int] = {}
        for r in runs:
            for key in {k for m in r["mismatch"] for k in m["estimate"]}:
                names[key] = names.get(key, 0) + 1
        all_scores = [f for r in runs for f in r["faults"]]
        out["specs"][spec] = {
            "kinds": kinds,
            "right_within_1s": sum(f["flagged"] and f["right"] for f in all_scores)
            / max(1, len(all_scores)),
            "nominal_hours": hours, "false_alarms": false,
            "false_alarms_per_hour": false / hours if hours else math.nan,
            "runs": len(runs), "runs_with_one_mismatch": sum(n == 1 for n in mismatch_runs),
            "runs_with_a_mismatch": sum(n >= 1 for n in mismatch_runs),
            "mismatch_names_dominant_link": (sum(named), len(named)),
            "mismatch_names_coulomb_friction": (sum(friction), len(friction)),
            "mismatch_parameters": dict(sorted(names.items()))}
    out["calibration_leave_one_out"] = leave_one_out(results)
    errors: dict[str, list] = {}
    for res in results:
        for e in res["calibration"]:
            errors.setdefault(e["name"], []).append(e)
    out["calibration"] = {
        name: {"fitted": sum(e["fitted"] for e in es), "of": len(es),
               "not_observable": any(e["not_observable"] for e in es),
               "within_2_std": sum(abs(e["error_in_std"]) <= 2.0 for e in es if e["fitted"]),
               "relative_error_rms": float(np.sqrt(np.mean([e["relative_error"] ** 2 for e in es
                                                            if e["fitted"]]))) if any(
                   e["fitted"] for e in es) else math.nan,
               "relative_error_max": max((abs(e["relative_error"]) for e in es if e["fitted"]),
                                         default=math.nan),
               "error_in_std_max": max((abs(e["error_in_std"]) for e in es if e["fitted"]),
                                       default=math.nan)}
        for name, es in errors.items()}
    return out


def markdown(summary: dict) -> str:
    """The campaign's tables (docs/lockstep.md)."""
    spec_names = ("uncalibrated", "commissioned")
    lines = [f"{summary['profiles']} drawn rigs; per fault kind, uncalibrated / commissioned "
             "spec:", "",
             "| fault | faults (during a move) | flagged within 1 s | right cause, place and "
             "channel within 1 s | latency p50 / p95 (s) |", "| --- | --- | --- | --- | --- |"]
    for kind in FAULT_KINDS:
        k = [summary["specs"][s]["kinds"][kind] for s in spec_names]
        latency = " / ".join(f"{x['latency_p50_s']:.3f} / {x['latency_p95_s']:.3f}" for x in k)
        moved = " (from the move after an onset at rest: " + " / ".join(
            str(x["from_move"]) for x in k) + ")" if kind in MOTION_REVEALED else ""
        lines.append(f"| {kind} | {k[0]['faults']} ({k[0]['during_move']}) | "
                     + " / ".join(f"{100 * x['flagged_within_1s']:.0f} %" for x in k) + " | "
                     + " / ".join(f"{100 * x['right_within_1s']:.0f} %" for x in k) + " | "
                     + latency + moved + " |")
    lines += ["", "| | uncalibrated | commissioned |", "| --- | --- | --- |"]
    s = [summary["specs"][n] for n in spec_names]
    lines.append("| all faults: right within 1 s | " + " | ".join(
        f"{100 * x['right_within_1s']:.1f} %" for x in s) + " |")
    lines.append("| false alarms per hour of nominal running | " + " | ".join(
        f"{x['false_alarms_per_hour']:.2f} ({x['false_alarms']} in {x['nominal_hours']:.2f} h)"
        for x in s) + " |")
    lines.append("| runs with one model-mismatch report | " + " | ".join(
        f"{x['runs_with_one_mismatch']} of {x['runs']}" for x in s) + " |")
    lines.append("| ... naming the link furthest off (by 3 % or more) | " + " | ".join(
        f"{x['mismatch_names_dominant_link'][0]} of {x['mismatch_names_dominant_link'][1]}"
        for x in s) + " |")
    lines.append(f"| ... naming the Coulomb friction (where {FRICTION_NAMED_NM} N m or more off "
                 "the spec) | " + " | ".join(
                     "{} of {}".format(*x["mismatch_names_coulomb_friction"]) for x in s) + " |")
    lines.append("| what the reports name (runs) | " + " | ".join(
        ", ".join(f"{k} {v}" for k, v in x["mismatch_parameters"].items()) or "-" for x in s)
        + " |")
    lines += ["", "| parameter | fitted | within 2 s.d. (model-form part measured on the other "
              "rigs) | relative error RMS / max | largest error in statistical s.d. |",
              "| --- | --- | --- | --- | --- |"]
    loo = summary.get("calibration_leave_one_out", {})
    for name, c in summary["calibration"].items():
        if c["not_observable"]:
            lines.append(f"| {name} | not observable | | | |")
            continue
        held = loo.get(name)
        within = (f"{held['within_2_std']} of {held['of']} (largest {held['largest']:.2f})"
                  if held else f"{c['within_2_std']} of {c['fitted']}")
        lines.append(f"| {name} | {c['fitted']} of {c['of']} | {within} | "
                     f"{100 * c['relative_error_rms']:.2f} % / "
                     f"{100 * c['relative_error_max']:.2f} % | {c['error_in_std_max']:.2f} |")
    return "\n".join(lines)
