"""``twin commission`` and the fault campaign (issue 21).

Fast: the commissioning excitation visits every pose with steps of both signs and three sizes;
a drawn rig's faults are where the campaign says (after the mismatch window, one during a move).
Slow: one commissioning run end to end against the built-in emulator playing the issue's rig
(crank EJ +3.5 %, coupler +2 %, follower -4 %, Coulomb 0.03 N m, viscous 3e-4 N m s/rad, gauge
noise 1.3e-4 1/m), and two drawn rigs of the campaign.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli_process import twin_command
from load import judge_timing, run_too_busy
from hil.rig_profile import DEFAULT_PROFILE_PATH, load_rig_profile
from model_builder.spec_text import edited_spec_text
from twin.calibration.commission import HOLD_S, commissioning_reference
from twin.loop.configuration import load_configuration
from twin.loop.experiments import LOCKSTEP_REFERENCE
from validation.fault_campaign import (FAULT_KINDS, FIRST_ONSET_S, MOVE_S, draw_faults,
                                       draw_rig, false_alarm_summary, moves_of,
                                       profile_campaign)

CONFIG = load_configuration()
SPEC = CONFIG.linkage
ISSUE_RIG = {"stiffness.crank_ej_scale": 1.035, "stiffness.coupler_ej_scale": 1.02,
             "stiffness.follower_ej_scale": 0.96, "drive.coulomb_friction_nm": 0.03,
             "drive.viscous_friction_nm_s_per_rad": 3e-4, "gauges.noise_c1_per_m": 1.3e-4,
             "gauges.noise_c3_per_m": 1.3e-4}


def test_the_excitation_moves_both_ways_by_three_sizes_from_every_pose():
    """20 s: 13 steps 1.5 s apart over 0-45 deg, up and down from each of 0, 15, 30, 45 deg,
    by 15, 30 and 45 deg, the last one ending inside the run."""
    reference = commissioning_reference(SPEC, 20.0)
    angles = np.degrees([reference.initial_rad, *reference.angles_rad])
    steps = np.diff(angles)
    assert len(reference.times_s) == 13 and reference.times_s[-1] + HOLD_S <= 20.0 + 1e-9
    assert np.all(np.diff(reference.times_s) == pytest.approx(HOLD_S))
    assert set(np.round(np.abs(steps))) == {15.0, 30.0, 45.0}
    for pose in (0.0, 15.0, 30.0, 45.0):
        leaving = steps[np.isclose(angles[:-1], pose)]
        assert pose in (0.0, 45.0) or (np.any(leaving > 0) and np.any(leaving < 0)), pose
    assert angles.min() == pytest.approx(0.0) and angles.max() == pytest.approx(45.0)


def test_a_drawn_rigs_faults_come_after_the_mismatch_window_one_during_a_move():
    """Over many draws: every fault after the mismatch window (2.8 s) at the campaign's first
    onset or later, the second at least 1.2 s after the first, exactly one within 0.4 s of a
    move of the lockstep reference, every README kind drawn with both signs."""
    moves = moves_of(LOCKSTEP_REFERENCE, 40.0, CONFIG.sampling_time_s)
    signs = {kind: set() for kind in FAULT_KINDS}
    for i in range(60):
        rng = np.random.default_rng([21, i])
        drawn = draw_rig(rng, load_rig_profile(), SPEC, i)
        assert all(0.95 <= s <= 1.05 for s in drawn.profile.ej_scales)
        assert 0.005 <= drawn.profile.coulomb_friction_nm <= 0.05
        kinds = (FAULT_KINDS[i % 5], FAULT_KINDS[(i + 1) % 5])
        first, second = draw_faults(rng, kinds, moves)
        assert first.at_s >= FIRST_ONSET_S > CONFIG.monitor.mismatch_s
        assert second.at_s >= first.at_s + 1.2 - 1e-3
        during = [any(m <= f.at_s < m + MOVE_S for m in moves) for f in (first, second)]
        assert during == [first.during_move, second.during_move] and sum(during) == 1
        for f in (first, second):
            signs[f.kind].add("-" if "=-" in f.text or ":-" in f.text else "+")
    assert all(s == {"+", "-"} for s in signs.values()), signs


@pytest.mark.slow
def test_commissioning_the_issues_rig_end_to_end(tmp_path):
    """``twin commission --profile`` against the emulator playing the issue's rig: the
    calibrated crank and follower EJ within 2 % of the rig's, Coulomb friction within 15 %
    (issue 21's goals), every fitted number within 2 reported s.d. of the truth; the coupler not
    observable, the smoothing fixed; the report carries which rig it was.  The viscous friction's
    25 % is not asserted: 20 s of this excitation determine it to ~24 % (1 statistical s.d.,
    measured unpaced on this rig: -16 % +- 24 %), so a test of 25 % would fail one run in three
    on the noise alone (docs/calibration.md).  The calibration works on the frames the rig sent, whatever the load did to the
    commands (the delivered torque drives the fit), so those hold on any machine.  The check
    (the calibrated twin's gauge residuals on the same frames no larger than the base spec's,
    no event) is a real-time closed loop: asserted, unless it failed on a machine its own run
    measured too busy (late and lost commands have made its loop unstable at load 11-17)."""
    profile = tmp_path / "issue.toml"
    profile.write_text(edited_spec_text(DEFAULT_PROFILE_PATH.read_text(encoding="utf-8"),
                                        ISSUE_RIG, "test", digits=None), encoding="utf-8")
    out = tmp_path / "cal"
    done = twin_command("commission", "--profile", str(profile), "--out", str(out), "--json",
                        "--workers", "2", timeout_s=3600)
    report = json.loads(done.stdout)
    excitation = report["excitation"]
    if excitation["status"] != "completed":
        judge_timing(False, f"the excitation run {excitation['status']}: "
                     f"{excitation['message']}", run_too_busy(excitation))
        return
    assert report["out"] == str(out)          # --json adds where it wrote, as every command's
    assert json.loads((out / "report.json").read_text()) == {k: v for k, v in report.items()
                                                              if k != "out"}
    for name in ("calibrated.toml", "summary.json", "excitation/run.mcap",
                 "figures/rig_vs_twin.png"):
        assert (out / name).is_file(), name
    truth = {"crank_ej": 21.6 * 1.035, "follower_ej": 21.6 * 0.96, "coulomb": 0.03,
             "viscous": 3e-4}
    limits = {"crank_ej": 0.02, "follower_ej": 0.02, "coulomb": 0.15}
    estimates = {p["name"]: p for p in report["parameters"]}
    for name, true in truth.items():
        p = estimates[name]
        assert p["fitted"], p
        if name in limits:
            assert abs(p["estimate"] / true - 1.0) <= limits[name], (name, p["estimate"], true)
        assert abs(p["estimate"] - true) <= 2.0 * p["std"], (name, p)
    assert estimates["coupler_ej"]["not_observable"] and not estimates["coupler_ej"]["fitted"]
    assert "not observable" in estimates["coupler_ej"]["not_determined"]
    assert not report["fixed"]["motor.friction_smoothing_rad_per_s"]["fitted"]
    check = report["check"]
    assert check["rig_spec_sha256"] == excitation["emulator"]["rig_spec_sha256"]
    assert done.returncode == (0 if check["passed"] else 1), done.stderr[-3000:]
    if check["status"] == "completed":
        assert (out / "check" / "run.mcap").is_file()
    judge_timing(check["passed"], f"the check failed: {check['reasons']}",
                 run_too_busy(check) if check.get("real_time") else None)


def test_false_alarms_per_hour_count_each_spec_over_its_own_nominal_time():
    """Two rigs' long nominal runs (``nominal_task``'s results, by hand): per spec the hours are
    the sum of the runs' nominal time (each 600 s run less the 2.8 s mismatch window) and every
    false alarm of that spec is counted once, named by its rig; a spec with none reads 0 per
    hour, not NaN."""
    nominal_s = 600.0 - CONFIG.monitor.mismatch_s
    alarm = "t = 12.000 s  torque disturbance +0.19  actuator (drive, torque_gain 1.3)"
    results = [{"index": i, "duration_s": 600.0, "specs": {
        "uncalibrated": {"nominal_s": nominal_s, "false_alarms": [alarm] * (i + 1),
                         "mismatch": []},
        "commissioned": {"nominal_s": nominal_s, "false_alarms": [], "mismatch": []}}}
        for i in (3, 7)]
    table = false_alarm_summary(results)
    hours = 2 * nominal_s / 3600.0
    uncalibrated, commissioned = table["specs"]["uncalibrated"], table["specs"]["commissioned"]
    assert table["rigs"] == 2
    assert uncalibrated["nominal_hours"] == pytest.approx(hours)
    assert uncalibrated["false_alarms"] == 4 + 8
    assert uncalibrated["false_alarms_per_hour"] == pytest.approx(12 / hours)
    assert uncalibrated["alarms"][0].startswith("rig 3: ") and uncalibrated["alarms"][-1] \
        .startswith("rig 7: ")
    assert commissioned["false_alarms"] == 0 and commissioned["false_alarms_per_hour"] == 0.0


@pytest.mark.slow
@pytest.mark.parametrize("index", [0, 1])
def test_two_drawn_rigs_of_the_campaign(index):
    """Rigs 0 and 1 of the campaign (its seed), every README fault twice (two per run, one
    during a move): on the commissioned spec at least 8 of the 10 flagged within 1 s with the
    right cause, place and channel (the goal is 95 %: 8 or more of 10 at that rate but 1 %), no
    false alarm in the nominal minute; on the uncalibrated spec one model-mismatch report per
    run; every fitted EJ and the Coulomb friction within 3 reported s.d. of the truth (the goal,
    2 s.d. on 95 % of rigs, is a rate the campaign measures, docs/lockstep.md: a value whose
    s.d. is right falls outside 2 s.d. one time in 20, so six values of two rigs would fail one
    run in four; outside 3 s.d. one in 370: the s.d. is wrong, or the fit)."""
    result = profile_campaign(CONFIG, load_rig_profile(), index, 21)
    for spec, least in (("commissioned", 8), ("uncalibrated", 7)):
        runs = [r for r in result["runs"] if r["spec"] == spec]
        scores = [f for r in runs for f in r["faults"]]
        assert len(scores) == 10
        right = sum(f["flagged"] and f["right"] for f in scores)
        assert right >= least, (spec, [(f["text"], f["first"]) for f in scores])
        nominal = next(r for r in runs if r["run"] == "nominal")
        assert nominal["false_alarms"] == 0, (spec, nominal["events"])
        if spec == "uncalibrated":
            assert all(len(r["mismatch"]) <= 1 for r in runs)
    for e in result["calibration"]:
        if e["fitted"] and e["name"] in ("crank_ej", "follower_ej", "coulomb"):
            assert abs(e["error_in_std"]) <= 3.0, e
        assert math.isfinite(e["truth"])
