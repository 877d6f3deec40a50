"""The fault campaign (issue 21): drawn rigs, every README fault at random times and sizes, the
monitor on the uncalibrated and the commissioned spec; the model-form error of the calibration;
a paced subset that shows the unpaced path gives the same events.

    .venv/bin/python benchmarks/fault_campaign.py [--profiles 20] [--seed 21] [--workers 2]
        [--nominal 60] [--out runs/campaign] [--json]
    .venv/bin/python benchmarks/fault_campaign.py --model-error --profiles 14 --rigs 22,24,25
        --seed 2021
    .venv/bin/python benchmarks/fault_campaign.py --paced 3 --out runs/campaign
    .venv/bin/python benchmarks/fault_campaign.py --false-alarms 600 --out runs/campaign

Each rig is one Dask task (an embedded cluster of ``--workers`` processes, or ``--scheduler``),
its runs unpaced in the worker (:mod:`validation.fault_campaign`); results are appended to
``OUT/profile_campaign.jsonl`` as each rig finishes, so a stopped campaign resumes where it
stopped (same seed and folder), and each rig's frames and commissioned spec are kept in
``OUT/rig-INDEX.pickle`` (``--rescore`` scores them again, e.g. after a change of the monitor).  ``--paced K`` plays rigs 0 .. K-1's first fault run again through ``twin
run`` (the emulator process, real UDP, real time) and compares its events with the unpaced
run's.  ``--false-alarms S`` plays a nominal run of S seconds on each rig the campaign kept
(``OUT/false_alarms.json``: the hours of nominal running per spec and every false alarm; results
in ``OUT/nominal_task.jsonl``, resumed the same way).  Run it with ``nice -n 10`` on a shared machine: it is CPU-bound for an hour or more.
"""

from __future__ import annotations

import argparse
import json
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from hil.rig_profile import load_rig_profile
from model_builder.spec_text import edited_spec_text
from twin.loop.configuration import load_configuration
from twin.loop.jsonio import dumps
from twin.studies.runner import study_client
from validation.fault_campaign import (FAULT_KINDS, draw_faults, draw_rig,
                                       false_alarm_summary, markdown, model_error_task,
                                       moves_of, nominal_task, profile_campaign, score_rig,
                                       stored_campaign, summarise)
from validation.model_form import model_form_table


def profile_text(profile, base_text: str) -> str:
    """A drawn rig's profile file: the default profile's text with its numbers."""
    values = {"stiffness.crank_ej_scale": profile.ej_scales[0],
              "stiffness.coupler_ej_scale": profile.ej_scales[1],
              "stiffness.follower_ej_scale": profile.ej_scales[2],
              "masses.mass_b_delta_kg": profile.mass_b_delta_kg,
              "masses.mass_c_delta_kg": profile.mass_c_delta_kg,
              "drive.coulomb_friction_nm": profile.coulomb_friction_nm,
              "drive.viscous_friction_nm_s_per_rad": profile.viscous_friction_nm_s_per_rad,
              "gauges.noise_c1_per_m": profile.gauge_noise_per_m[0],
              "gauges.noise_c3_per_m": profile.gauge_noise_per_m[1]}
    return edited_spec_text(base_text, values, f"drawn rig {profile.name}", digits=None)


def paced_subset(results: list[dict], k: int, seed: int, folder: Path) -> list[dict]:
    """Rigs 0 .. k-1's first fault run through ``twin run`` (paced) against the unpaced rerun."""
    from hil.emulated_rig import EmulatedRig
    from hil.faults import parse_faults
    from twin.logs.replay import rerun
    from twin.logs.unpaced import unpaced_frames
    from twin.loop.experiments import LOCKSTEP_REFERENCE

    configuration = load_configuration()
    base = load_rig_profile()
    base_text = Path(base.source).read_text(encoding="utf-8")
    out = []
    for result in results[:k]:
        rng = np.random.default_rng([seed, result["index"]])
        drawn = draw_rig(rng, base, configuration.linkage, result["index"])
        moves = moves_of(LOCKSTEP_REFERENCE, 30.0, configuration.sampling_time_s)
        faults = draw_faults(np.random.default_rng([seed, result["index"], 7]),
                             (FAULT_KINDS[0], FAULT_KINDS[3]), moves)
        duration = max(f.at_s for f in faults) + 3.2
        path = folder / f"drawn-{result['index']}.toml"
        path.write_text(profile_text(drawn.profile, base_text), encoding="utf-8")
        argv = [sys.executable, "-m", "twin.cli", "run", "--profile", str(path), "--duration",
                f"{duration:g}", "--seed", str(drawn.profile.seed), "--json"]
        for f in faults:
            argv += ["--fault", f.text]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=duration + 600)
        if done.returncode != 0:
            raise SystemExit(f"twin run failed:\n{done.stderr}")
        paced = json.loads(done.stdout)
        offset = paced["frames"]["first_sequence"] * configuration.sampling_time_s
        rig = EmulatedRig(configuration.linkage, drawn.profile, configuration.signals,
                          faults=parse_faults([f.text for f in faults]), seed=drawn.profile.seed)
        frames = unpaced_frames(configuration, rig, LOCKSTEP_REFERENCE, duration)
        unpaced = rerun(frames, configuration).events
        pairs = list(zip(paced["divergence_events"], unpaced))
        out.append({"rig": result["index"], "faults": [f.text for f in faults],
                    "paced": [f"{e['t'] + offset:.3f} {e['kind']} {e['cause']} ({e['where']})"
                              for e in paced["divergence_events"]],
                    "unpaced": [e.summary for e in unpaced],
                    "same": len(paced["divergence_events"]) == len(unpaced) and all(
                        (a["kind"], a["cause"], a["where"]) == (b.kind, b.cause, b.where)
                        and abs(a["t"] + offset - b.t) <= 0.05 for a, b in pairs),
                    "late_commands": paced["late_commands"],
                    "superseded": paced["frames"]["superseded"]})
        print(f"paced rig {result['index']}: same events: {out[-1]['same']}", file=sys.stderr,
              flush=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profiles", type=int, default=20)
    p.add_argument("--seed", type=int, default=21)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scheduler", default=None)
    p.add_argument("--nominal", type=float, default=60.0, help="nominal run per rig (s)")
    p.add_argument("--commission", type=float, default=20.0, help="excitation per rig (s)")
    p.add_argument("--out", type=Path, default=Path("runs/campaign"))
    p.add_argument("--model-error", action="store_true",
                   help="measure the calibration's model-form error instead")
    p.add_argument("--rigs", default="", metavar="I,J,...",
                   help="with --model-error: these rigs of the seed too (e.g. those drawn near "
                        "the top of the Coulomb spread)")
    p.add_argument("--paced", type=int, default=0, metavar="K",
                   help="also play K rigs paced (a gauge bias and a follower stiffness change)")
    p.add_argument("--false-alarms", type=float, default=0.0, metavar="S",
                   help="instead: a nominal run of S seconds on each rig OUT has played, on "
                        "both specs (false alarms per hour)")
    p.add_argument("--rescore", action="store_true",
                   help="score the kept rigs of OUT again instead of playing them")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    configuration = load_configuration()
    base = load_rig_profile()
    args.out.mkdir(parents=True, exist_ok=True)

    def note(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    if args.rescore:
        paths = sorted(args.out.glob("rig-*.pickle"), key=lambda p: int(p.stem.split("-")[1]))
        results = []
        for path in paths:
            results.append(score_rig(configuration, pickle.loads(path.read_bytes())))
            note(f"{path.stem} scored ({len(results)} of {len(paths)})")
        return _report(results, args)
    with study_client(args.scheduler, args.workers) as client:
        if args.false_alarms:
            missing = [i for i in range(args.profiles)
                       if not (args.out / f"rig-{i}.pickle").exists()]
            if missing:
                raise SystemExit(f"--false-alarms: rigs {missing} of --profiles "
                                 f"{args.profiles} were not played into {args.out}")
            results = stored_campaign(args.out, nominal_task, args.profiles, args.seed, client,
                                      configuration, base, args.false_alarms,
                                      str(args.out.resolve()), progress=note)
            table = false_alarm_summary(results)
            (args.out / "false_alarms.json").write_text(dumps(table, indent=1) + "\n",
                                                        encoding="utf-8")
            print(dumps(table, indent=1))
            return 0
        if args.model_error:
            extra = tuple(int(i) for i in args.rigs.split(",") if i.strip())
            results = stored_campaign(args.out, model_error_task, args.profiles, args.seed,
                                      client, configuration, base, args.commission,
                                      progress=note, extra=extra)
            table = model_form_table(results)
            (args.out / "model_error.json").write_text(dumps(table, indent=1) + "\n",
                                                       encoding="utf-8")
            print(dumps(table, indent=1))
            return 0
        results = stored_campaign(args.out, profile_campaign, args.profiles, args.seed,
                                  client, configuration, base, args.nominal, args.commission,
                                  str(args.out.resolve()), progress=note)
    return _report(results, args)


def _report(results: list[dict], args) -> int:
    """The campaign's summary and tables into OUT (and on stdout)."""
    summary = summarise(results)
    if args.paced:
        with tempfile.TemporaryDirectory(prefix="campaign-") as folder:
            summary["paced"] = paced_subset(results, args.paced, args.seed, Path(folder))
    (args.out / "summary.json").write_text(dumps(summary, indent=1) + "\n", encoding="utf-8")
    (args.out / "table.md").write_text(markdown(summary) + "\n", encoding="utf-8")
    print(dumps(summary) if args.json else markdown(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
