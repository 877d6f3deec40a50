"""The main job (``twin run`` / ``make run``): the most complete thing the twin does today.

1. The ERLS model's modes at the rest position (crank free and locked) against Table 2.
2. An open loop: 1.5 s of rocking under the holding torque + 0.2 N m at 2 Hz, with the elastic
   frequencies measured from the response (they must agree with the modes).
3. The paper's step experiment with and without vibration control against Table 4 (Figs. 5-8).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controller.config import load_controller_config
from hil.signals import load_signal_config
from model_builder.erls import build_erls, modes
from model_builder.erls_plant import ErlsPlant
from model_builder.spec import LinkageSpec
from validation.jsonio import dumps
from validation.paper import TABLE2_NUMERICAL_HZ, TABLE4_NUMERICAL
from validation.scenarios import RockingTorque
from validation.spectra import response_frequencies
from validation.step import run_step, write_csv
from validation.step_figures import step_figures

TICK_S = 2e-3
OPEN_LOOP_S = 1.5


def run_main_job(spec: LinkageSpec, out: Path, progress: Callable[[str], None]) -> dict:
    """Run the three stages, write their files into ``out``, return the summary object."""
    out.mkdir(parents=True, exist_ok=True)
    summary = {"spec": spec.source, "erls_mesh": list(spec.erls_mesh)}

    progress("1/3 modes of the ERLS model at alpha = 0")
    model = build_erls(spec)
    free, locked = modes(model, 0.0, "free"), modes(model, 0.0, "locked")
    summary["modes"] = {"free": free.as_json(6), "locked": locked.as_json(6),
                        "table2_numerical_hz": TABLE2_NUMERICAL_HZ}

    progress("2/3 open loop: holding torque + 0.2 N m at 2 Hz for 1.5 s")
    plant = ErlsPlant(spec)
    plant.reset(0.0)
    torque = RockingTorque(plant.holding_torque_nm, 0.2, 2.0, free.rigid_rate_1_per_s)
    rows = []
    for k in range(round(OPEN_LOOP_S / TICK_S)):
        tau = torque(k * TICK_S)
        m = plant.advance(tau, TICK_S)
        rows.append((m.t_s, tau, m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m))
    data = np.array(rows)
    with (out / "open_loop.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "torque_nm", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m"])
        w.writerows(rows)
    measured = response_frequencies(data[:, 0], data[:, 3:6], free)
    summary["open_loop"] = {
        "alpha_range_deg": [math.degrees(data[:, 2].min()), math.degrees(data[:, 2].max())],
        "response_frequencies_hz": measured}

    progress("3/3 step experiment (+45 deg at 0.1 s), with and without vibration control")
    gains = load_controller_config(spec.source, fallback=True)
    signals = load_signal_config(spec.source, fallback=True)
    runs = [run_step(spec, gains, signals, vibration_control=v) for v in (True, False)]
    step_dir = out / "step"
    step_dir.mkdir(exist_ok=True)
    for r in runs:
        write_csv(r, step_dir / f"step_{'with' if r.vibration_control else 'without'}"
                              f"_vibration_control.csv")
    step_figures(runs, step_dir)
    summary["step"] = {"with_vibration_control": runs[0].summary(),
                       "without_vibration_control": runs[1].summary(),
                       "table4_numerical": vars(TABLE4_NUMERICAL)}
    (out / "summary.json").write_text(dumps(summary, indent=2))
    return summary


def format_summary(summary: dict) -> str:
    """The human report of :func:`run_main_job`."""
    lines = []
    m = summary["modes"]
    lines.append(f"ERLS modes at alpha = 0 (mesh {','.join(map(str, summary['erls_mesh']))})")
    lines.append(f"  crank free:   {', '.join(f'{f:.2f}' for f in m['free']['frequencies_hz'][:4])}"
                 f" Hz;  rigid saddle +/-{m['free']['rigid_rate_1_per_s']:.3f} 1/s")
    lines.append(f"  crank locked: "
                 f"{', '.join(f'{f:.2f}' for f in m['locked']['frequencies_hz'][:4])} Hz")
    for link in ("crank", "follower"):
        f, ref = m["free"]["links"][link], m["table2_numerical_hz"][link]
        lines.append(f"  {link:<8} {f:7.2f} Hz   Table 2: {ref:.2f} Hz ({(f / ref - 1):+.2%})")
    ol = summary["open_loop"]
    lines.append("Open loop, 1.5 s rocking: alpha in "
                 f"[{ol['alpha_range_deg'][0]:.2f}, {ol['alpha_range_deg'][1]:.2f}] deg; "
                 "frequencies measured from the response: "
                 + ", ".join(f"{k} {v:.2f} Hz" for k, v in ol["response_frequencies_hz"].items()))
    st = summary["step"]
    ref = st["table4_numerical"]
    lines.append("Step +45 deg at 0.1 s (times from the step)   with VC   without   Table 4")
    for key, name in (("overshoot_pct", "overshoot (%)"), ("settling_time_s", "settling (s)"),
                      ("rise_time_s", "rise 10-90 % (s)"), ("response_time_s", "response (s)")):
        lines.append(f"  {name:<40}{st['with_vibration_control'][key]:>8.3f}"
                     f"{st['without_vibration_control'][key]:>10.3f}{ref[key]:>10.3f}")
    lines.append(f"  {'peak torque (N m)':<40}{st['with_vibration_control']['peak_torque_nm']:>8.3f}"
                 f"{st['without_vibration_control']['peak_torque_nm']:>10.3f}")
    return "\n".join(lines)
