"""The paper's step experiment on the ERLS plant against Table 4 (and on Exudyn, slow)."""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.config import load_controller_config
from controller.scheme import PaperController
from hil.signals import load_signal_config
from model_builder.engines import make_plant
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from twin.cli import main
from twin.loop.discrete import ControlLoop, ticks_for
from twin.loop.configuration import load_configuration
from twin.loop.experiments import PAPER_STEP, record_columns, run_step
from twin.loop.metrics import (curvature_decay_s, detrended_rms, first_crossing_s,
                                settling_instant_s, step_features, step_run_features)
from validation.paper import MOTOR_TORQUE_LIMIT_NM, SAMPLING_TIME_S, TABLE4_NUMERICAL

CONFIG = load_configuration()
SPEC = load_spec()
GAINS = load_controller_config(DEFAULT_SPEC_PATH)
SIGNALS = load_signal_config(DEFAULT_SPEC_PATH)
N = GAINS.n_detrend_samples
T4 = TABLE4_NUMERICAL


@pytest.fixture(scope="module")
def with_vc():
    return run_step(CONFIG, vibration_control=True)


@pytest.fixture(scope="module")
def without_vc():
    return run_step(CONFIG, vibration_control=False)


# --- metrics on signals whose features are known exactly --------------------------------------

def test_metrics_on_a_first_order_step():
    """y = 1 - exp(-(t - 0.1)/tau): rise tau ln 9, response tau ln 2, settling tau ln 20."""
    tau = 0.05
    t = np.arange(0.0, 1.5, 1e-4)
    y = np.where(t >= 0.1, 1 - np.exp(-(t - 0.1) / tau), 0.0)
    over_deg, over_pct, settling, rise, response = step_features(t, y, 0.1, 0.0, 1.0)
    assert over_deg == over_pct == 0.0
    assert rise == pytest.approx(tau * math.log(9), abs=1e-4)
    assert response == pytest.approx(tau * math.log(2), abs=1e-4)
    assert settling == pytest.approx(tau * math.log(20), abs=1e-4)


def test_metrics_overshoot_and_crossings_by_hand():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    y = np.array([0.0, 0.0, 0.5, 1.2, 0.97, 1.0])    # |err| at 0.3, 0.4 s: 0.2, 0.03
    assert first_crossing_s(t, y, 0.25, 0.1) == pytest.approx(0.15)
    assert settling_instant_s(t, y, 1.0, 0.05, 0.1) == pytest.approx(0.3 + 0.15 / 0.17 * 0.1)
    assert step_features(t, math.radians(45) * y, 0.1, 0.0, math.radians(45))[:2] == (
        pytest.approx(9.0), pytest.approx(20.0))


def test_decay_of_a_damped_oscillation():
    """exp(-t/tau) sin: the envelope falls to 10 % after tau ln 10 (to a period's resolution)."""
    t = np.arange(0.0, 1.5, SAMPLING_TIME_S)
    tau, f = 0.08, 76.0
    c = np.where(t >= 0.1, np.exp(-(t - 0.1) / tau) * np.sin(2 * np.pi * f * (t - 0.1)), 0.0)
    assert curvature_decay_s(t, 0.2 + c, 0.1, N) == pytest.approx(tau * math.log(10),
                                                                   abs=1 / f)
    assert math.isnan(curvature_decay_s(t, np.sin(2 * np.pi * f * t), 0.1, N))


def test_decay_of_a_record_without_samples_after_the_step_is_not_a_number():
    """A record cut short at the step, or whose frames after it never came (NaN), shows no decay."""
    t = np.arange(0.0, 0.5, SAMPLING_TIME_S)
    c = np.sin(2 * np.pi * 76.0 * t)
    assert math.isnan(curvature_decay_s(t, c, 1.0, N))
    assert math.isnan(curvature_decay_s(t, np.where(t >= 0.1, np.nan, c), 0.1, N))


# --- the experiment against Table 4 --------------------------------------------------------------

def test_overshoot_matches_table4(with_vc):
    assert abs(step_run_features(with_vc).overshoot_pct - T4.overshoot_pct) <= 2.0


def test_settling_matches_table4(with_vc):
    assert step_run_features(with_vc).settling_time_s == pytest.approx(T4.settling_time_s, rel=0.10)


def test_rise_and_response_match_table4(with_vc):
    assert step_run_features(with_vc).rise_time_s == pytest.approx(T4.rise_time_s, rel=0.15)
    assert step_run_features(with_vc).response_time_s == pytest.approx(T4.response_time_s, rel=0.15)


def test_peak_torque_below_motor_limit_and_above_the_uncontrolled_case(with_vc, without_vc):
    """Section 6: vibration control raises the peak torque 'considerably', still below 11 N m."""
    assert step_run_features(with_vc).peak_torque_nm < MOTOR_TORQUE_LIMIT_NM
    assert step_run_features(with_vc).peak_torque_nm > 1.3 * step_run_features(without_vc).peak_torque_nm


def test_vibration_control_damps_the_curvatures(with_vc, without_vc):
    """Without vibration control the oscillations persist: >= 3x the detrended RMS at 0.3-0.6 s."""
    a, b = with_vc.columns(), without_vc.columns()
    for key in ("c1_per_m", "c3_per_m"):
        rms_with = detrended_rms(a["t_s"], a[key], N, (0.3, 0.6))
        rms_without = detrended_rms(b["t_s"], b[key], N, (0.3, 0.6))
        assert rms_without >= 3.0 * rms_with, key


def test_record_holds_every_tick_and_term(with_vc):
    cols = with_vc.columns()
    assert len(with_vc.records) == ticks_for(1.5, SAMPLING_TIME_S)
    assert cols["t_s"][-1] == pytest.approx(1.5)
    parts = sum(cols[k] for k in ("proportional_nm", "derivative_nm", "integral_nm",
                                  "gravity_nm", "vibration_c1_nm", "vibration_c3_nm"))
    assert cols["total_unlimited_nm"] == pytest.approx(parts)
    assert np.abs(cols["torque_nm"] - cols["total_nm"]).max() <= SIGNALS.torque_lsb_nm / 2
    assert np.abs(cols["rate_limited_sectors_per_s"]).max() == GAINS.s1_sectors_per_s


def _detrended_growth(cfg, key: str) -> tuple[float, float]:
    """Detrended RMS of ``key`` over 0.1-0.2 s and 0.5-0.6 s of the step run with ``cfg``."""
    records = []
    loop = ControlLoop(make_plant("erls", SPEC), PaperController(cfg, SPEC), SIGNALS,
                       PAPER_STEP.reference(), sink=records.append)
    loop.reset(0.0)
    loop.run(ticks_for(0.6, SAMPLING_TIME_S))
    c = record_columns(tuple(records))
    return (detrended_rms(c["t_s"], c[key], N, (0.1, 0.2)),
            detrended_rms(c["t_s"], c[key], N, (0.5, 0.6)))


@pytest.mark.parametrize("field, key", [("vibration_sign_c1", "c1_per_m"),
                                        ("vibration_sign_c3", "c3_per_m")])
def test_the_chosen_vibration_sign_damps_and_the_other_grows(field, key):
    right = _detrended_growth(GAINS, key)
    wrong = _detrended_growth(replace(GAINS, **{field: -getattr(GAINS, field)}), key)
    assert right[1] < 0.1 * right[0]
    assert wrong[1] > 2.0 * wrong[0]


def test_per_sample_integral_reading_misses_table4():
    """M_i = Ki sum(e) (Ki in N m/sector) saturates at 2.25 N m and overshoots far beyond 12.84 %."""
    run = run_step(replace(CONFIG, controller=replace(GAINS, integral_reading="per_sample")))
    assert step_run_features(run).overshoot_pct > 4 * T4.overshoot_pct


def test_cli_step_json_and_files(tmp_path: Path, capsys):
    assert main(["step", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"overshoot_deg", "overshoot_pct", "settling_time_s", "rise_time_s",
            "response_time_s", "peak_torque_nm", "c1_decay_s", "c3_decay_s", "wall_time_s",
            "status"} <= set(out)
    assert out["status"] == "completed"
    assert abs(out["overshoot_pct"] - T4.overshoot_pct) <= 2.0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["fig5_alpha.png", "fig6_c1.png", "fig7_c3.png", "fig8_torque.png",
                     "run.mcap", "step_with_vibration_control.csv",
                     "step_without_vibration_control.csv", "summary.json"]
    header = (tmp_path / "step_with_vibration_control.csv").read_text().splitlines()[0]
    for column in ("t_s", "reference_rad", "alpha_rad", "encoder_count", "adc_c1",
                   "sensed_sectors", "derivative_nm", "gravity_nm", "vibration_c3_nm",
                   "torque_nm"):
        assert column in header.split(",")


def test_cli_step_table(capsys):
    assert main(["step", "--no-vibration-control"]) == 0
    text = capsys.readouterr().out
    assert "without vibration control" in text and "Table 4 num" in text


# --- the same loop on the independent engine -----------------------------------------------------

@pytest.mark.slow
def test_exudyn_step_matches_erls(with_vc):
    pytest.importorskip("model_builder.exudyn_model")
    run = run_step(CONFIG, engine="exudyn")
    e, x = step_run_features(with_vc), step_run_features(run)
    assert x.overshoot_pct == pytest.approx(e.overshoot_pct, rel=0.10)
    assert x.settling_time_s == pytest.approx(e.settling_time_s, rel=0.10)
    assert x.rise_time_s == pytest.approx(e.rise_time_s, rel=0.10)
    assert x.response_time_s == pytest.approx(e.response_time_s, rel=0.10)


def test_ramp_invariant_lowpass_matches_the_finely_sampled_drive_filter(with_vc):
    """The drive filters continuously; the loop sees alpha every T.  Run the filter on the plant
    read 8x per tick as the reference: the ramp-invariant discretisation at T reproduces its
    overshoot to 0.02 deg, the step-invariant one is off by > 5x that."""
    from validation.step_variants import run_variants
    results = {r.variant.name: r.with_vc for r in run_variants(
        CONFIG, ["lowpass sampled at T/8", "lowpass zoh"])}
    fine = results["lowpass sampled at T/8"].overshoot_deg
    assert abs(step_run_features(with_vc).overshoot_deg - fine) < 0.02
    assert abs(results["lowpass zoh"].overshoot_deg - fine) > 0.1
