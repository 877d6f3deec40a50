"""The lockstep twin's figures over seeded runs: false alarms, timing, detection delays.

Every run is a real ``twin run --json`` on the built-in emulator (separate processes, real UDP
on 127.0.0.1, real time), so a full pass takes about as long as its runs add up to (the default:
10 nominal runs of 60 s, then 5 seeds of each fault, ~25 min).

1. **Nominal**: ``--seeds`` runs of ``--duration`` s on the default profile: divergence events
   (false alarms, the goal is none), the rig's events (a silence is a stall of a process on this
   machine), late commands (sent more than 1 ms after their frame arrived) as a share of the
   frames, frames passed over (a newer one had come when the host was ready) and answers the
   next frame does not name as applied, per-frame compute (twin + monitor) p50 / p99,
   frame-to-command p99, the emulator's tick compute p99 and its clock slips.
2. **Faults** at ``--onset`` s, each over ``--fault-seeds`` seeds: whether the first event names
   the right channel and cause, and its detection delay (median, worst) against the deadline of
   issue 9 (sensor 0.2 s, drive gain 0.5 s, stiffness and mass 1 s).
3. **Network faults** (5 % packet loss, 3 ms delay) over the same seeds: divergence events.

``--model erls-modal`` measures the modal ERLS twin the same way (``twin run --model``).

Run: ``.venv/bin/python benchmarks/lockstep_runs.py [--seeds N] [--duration S] [--model M]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

T_S = 0.002
FAULTS = {
    # fault: (channel or None for any, cause, deadline s)
    "gauge-bias=C3:+0.02": ("C3", "sensor", 0.2),
    "encoder-glitch=100": ("alpha", "sensor", 0.2),
    "torque-gain=-15%": ("torque", "actuator", 0.5),
    "follower-stiffness=-10%": ("C3", "stiffness", 1.0),
    "tip-mass=+0.05kg": (None, "load", 1.0),
}
NETWORK_FAULTS = ("packet-loss=5%", "delay=3ms")


def lockstep_run(duration_s: float, seed: int, faults: tuple[str, ...] = (),
                 model: str = "erls") -> dict:
    """One ``twin run --json`` on the built-in emulator, the twin on ``model``: its summary."""
    argv = [sys.executable, "-m", "twin.cli", "run", "--duration", f"{duration_s:g}",
            "--seed", str(seed), "--model", model, "--json"]
    for fault in faults:
        argv += ["--fault", fault]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 300)
    if done.returncode != 0:
        raise SystemExit(f"twin run {' '.join(argv[3:])} failed:\n{done.stderr}")
    return json.loads(done.stdout)


def nominal(seeds: int, duration_s: float, model: str) -> dict:
    runs = []
    for seed in range(seeds):
        print(f"nominal run {seed + 1}/{seeds} ({duration_s:g} s)", file=sys.stderr, flush=True)
        s = lockstep_run(duration_s, seed, model=model)
        runs.append({"seed": seed, "divergence_events": len(s["divergence_events"]),
                     "events": [f"{e['t']:.3f} s {e['channel']} {e['kind']} {e['cause']}"
                                for e in s["divergence_events"]],
                     "rig_events": [e["kind"] for e in s["rig_events"]],
                     "late_commands_pct": 100.0 * s["late_commands"] / s["frames"]["received"],
                     "passed_over_pct": 100.0 * s["frames"]["superseded"]
                     / s["frames"]["received"],
                     "not_applied_pct": 100.0 * s["commands_not_applied"]
                     / max(1, s["commands_sent"]),
                     "tick_p50_ms": s["tick_compute_ms"]["p50"],
                     "tick_p99_ms": s["tick_compute_ms"]["p99"],
                     "command_p99_ms": s["tick_compute_ms"]["host_command_p99"],
                     "emulator_p99_ms": s["emulator"]["compute_ms"]["p99"],
                     "emulator_slips": s["emulator"]["slips"]})
    return {"runs": runs, "false_alarms": sum(r["divergence_events"] for r in runs),
            "late_commands_pct_max": max(r["late_commands_pct"] for r in runs),
            "passed_over_pct_max": max(r["passed_over_pct"] for r in runs),
            "not_applied_pct_max": max(r["not_applied_pct"] for r in runs),
            "tick_p99_ms_median": float(np.median([r["tick_p99_ms"] for r in runs])),
            "tick_p99_ms_max": max(r["tick_p99_ms"] for r in runs),
            "emulator_p99_ms_median": float(np.median([r["emulator_p99_ms"] for r in runs]))}


def detection(seeds: int, onset_s: float, model: str) -> dict:
    out = {}
    for fault, (channel, cause, deadline_s) in FAULTS.items():
        delays, right = [], 0
        for seed in range(seeds):
            print(f"{fault}@{onset_s:g}, seed {seed}", file=sys.stderr, flush=True)
            s = lockstep_run(onset_s + deadline_s + 0.5, seed, (f"{fault}@{onset_s:g}",), model)
            onset_host_s = onset_s - s["frames"]["first_sequence"] * T_S
            first = next((e for e in s["divergence_events"] if e["t"] >= onset_host_s - T_S),
                         None)
            early = [e for e in s["divergence_events"] if e["t"] < onset_host_s - T_S]
            if first is None or early:
                delays.append(float("inf"))
                continue
            delays.append(first["t"] - onset_host_s)
            right += first["cause"] == cause and channel in (None, first["channel"])
        finite = [d for d in delays if np.isfinite(d)]
        out[fault] = {"deadline_s": deadline_s, "right_channel_and_cause": right, "runs": seeds,
                      "delay_median_s": float(np.median(delays)),
                      "delay_worst_s": max(delays), "within_deadline": sum(
                          d <= deadline_s for d in finite)}
    return out


def network(seeds: int, duration_s: float, model: str) -> dict:
    out = {}
    for fault in NETWORK_FAULTS:
        events = []
        for seed in range(seeds):
            print(f"{fault}, seed {seed}", file=sys.stderr, flush=True)
            s = lockstep_run(duration_s, seed, (fault,), model)
            events.append(len(s["divergence_events"]))
        out[fault] = {"runs": seeds, "divergence_events": events}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="nominal runs")
    parser.add_argument("--duration", type=float, default=60.0, help="nominal run length, s")
    parser.add_argument("--fault-seeds", type=int, default=5)
    parser.add_argument("--onset", type=float, default=3.0, help="fault time, s")
    parser.add_argument("--model", choices=("erls", "erls-modal"), default="erls",
                        help="the twin's engine")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = {"model": args.model, "nominal": nominal(args.seeds, args.duration, args.model),
              "faults": detection(args.fault_seeds, args.onset, args.model),
              "network": network(args.fault_seeds, 10.0, args.model)}
    if args.json:
        print(json.dumps(result))
        return
    n = result["nominal"]
    print(f"nominal: {args.seeds} runs of {args.duration:g} s: {n['false_alarms']} false alarms; "
          f"late commands <= {n['late_commands_pct_max']:.3f} %, frames passed over <= "
          f"{n['passed_over_pct_max']:.3f} %, answers not applied <= "
          f"{n['not_applied_pct_max']:.3f} %; tick compute p99 median "
          f"{n['tick_p99_ms_median']:.3f} ms (max {n['tick_p99_ms_max']:.3f}); emulator p99 "
          f"median {n['emulator_p99_ms_median']:.3f} ms")
    for r in n["runs"]:
        print(f"  seed {r['seed']}: events {r['events'] or 'none'}, rig {r['rig_events'] or '-'}"
              f", late {r['late_commands_pct']:.3f} %, passed over {r['passed_over_pct']:.3f} %"
              f", not applied {r['not_applied_pct']:.3f} %, tick p99 {r['tick_p99_ms']:.3f} ms, "
              f"emulator p99 {r['emulator_p99_ms']:.3f} ms, slips {r['emulator_slips']}")
    print(f"faults at {args.onset:g} s over {args.fault_seeds} seeds:")
    for fault, f in result["faults"].items():
        print(f"  {fault:<26} right {f['right_channel_and_cause']}/{f['runs']}, within "
              f"{f['deadline_s']:g} s {f['within_deadline']}/{f['runs']}; delay median "
              f"{f['delay_median_s']:.3f} s, worst {f['delay_worst_s']:.3f} s")
    for fault, f in result["network"].items():
        print(f"  {fault:<26} divergence events per run {f['divergence_events']}")


if __name__ == "__main__":
    main()
