"""Each part of the section 4.3 controller against sequences computed by hand."""

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from controller.config import controller_config_from_table, load_controller_config
from controller.position import (DerivativeFilter, SaturatedIntegral, gravity_compensation_nm,
                                 position_error_sectors, proportional_nm)
from controller.scheme import PaperController
from controller.vibration import (MovingAverageDetrender, detrend_previous_mean,
                                  vibration_torque_nm)
from hil.signals import load_signal_config, rad_to_sectors, sectors_to_rad
from model_builder.errors import SpecError
from model_builder.rigid import gravity_torque_nm
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from model_builder.tables import TableReader
from validation.paper import MOTOR_TORQUE_LIMIT_NM, SAMPLING_TIME_S

T, TC, S1 = 2e-3, 5e-2, 12e3


def test_defaults_are_table3():
    c = load_controller_config(DEFAULT_SPEC_PATH)
    assert (c.kp_nm_per_sector, c.kd_nm_s_per_sector, c.s1_sectors_per_s, c.tc_s) == (
        480e-6, 140e-6, 12e3, 5e-2)
    assert (c.ki_nm_per_sector_s, c.s2_sectors, c.s3_sectors) == (1.5e-2, 5, 150)
    assert (c.kc1_nm2, c.kc3_nm2, c.n_detrend_samples) == (12, 60, 35)
    assert c.sampling_time_s == SAMPLING_TIME_S
    assert c.torque_limit_nm == MOTOR_TORQUE_LIMIT_NM


def test_sector_units():
    signals = load_signal_config(DEFAULT_SPEC_PATH)
    assert signals.sector_deg == pytest.approx(2.197e-2, abs=5e-6)      # section 5
    assert rad_to_sectors(math.radians(45.0), signals) == pytest.approx(2048.0)
    assert sectors_to_rad(2048, signals) == pytest.approx(math.pi / 4)


def test_position_error_and_proportional():
    assert position_error_sectors(2048.0, 2000) == 48.0
    assert proportional_nm(480e-6, 2048.0) == pytest.approx(0.98304)


def test_derivative_tustin_step_by_hand():
    d = DerivativeFilter(TC, T, S1, "tustin")
    b, a = 2 / (T + 2 * TC), (2 * TC - T) / (T + 2 * TC)   # 19.6078 1/s, 0.960784
    out = [d.step(e)[0] for e in (0.0, 100.0, 100.0, 100.0)]
    assert out == pytest.approx([0.0, 100 * b, 100 * b * a, 100 * b * a * a])
    assert out[1] == pytest.approx(1960.784, rel=1e-6)


def test_derivative_backward_euler_step_by_hand():
    d = DerivativeFilter(TC, T, S1, "backward_euler")
    out = [d.step(e)[0] for e in (0.0, 100.0, 100.0)]
    assert out == pytest.approx([0.0, 100 / (T + TC), 100 / (T + TC) * TC / (T + TC)])


@pytest.mark.parametrize("method, pole", [("tustin", (2 * TC - T) / (2 * TC + T)),
                                          ("backward_euler", TC / (TC + T))])
def test_derivative_ramp_tends_to_slope(method, pole):
    """e = r t gives y_k = r (1 - pole^k) for both rules, -> r like s/(1+s Tc) does."""
    r = 1000.0
    d = DerivativeFilter(TC, T, S1, method)
    ks = np.arange(1, 400)
    out = np.array([d.step(r * k * T)[0] for k in ks])
    assert out == pytest.approx(r * (1 - pole**ks), rel=1e-9)
    # the exact pole exp(-T/Tc): Tustin is off by ~(T/Tc)^3/12, the backward rule by ~(T/Tc)^2/2
    bound = (T / TC) ** 3 / 12 * 1.1 if method == "tustin" else (T / TC) ** 2 / 2
    assert abs(pole - math.exp(-T / TC)) < bound


def test_derivative_saturation_limits_output_not_state():
    """A 45 deg step (2048 sectors) drives the rate to 40157 sectors/s, limited to S1."""
    d = DerivativeFilter(TC, T, S1, "tustin")
    b, a = 2 / (T + 2 * TC), (2 * TC - T) / (T + 2 * TC)
    raw, lim = zip(*[d.step(2048.0) for _ in range(40)])
    expected = 2048 * b * a ** np.arange(40)
    assert raw == pytest.approx(expected)
    assert lim == pytest.approx(np.minimum(expected, S1))
    assert lim[0] == S1 and lim[30] == S1 and lim[31] < S1   # 40157 a^k < 12e3 from k = 31
    d.reset(0.0)
    assert d.step(-2048.0)[1] == -S1


def test_derivative_saturation_of_the_state():
    """limit="state": the clipped 12e3 is remembered, so the next sample is a * 12e3."""
    d = DerivativeFilter(TC, T, S1, "tustin", "state")
    a = (2 * TC - T) / (T + 2 * TC)
    out = [d.step(2048.0) for _ in range(3)]
    assert out[0][1] == S1
    assert out[1] == pytest.approx((a * S1, a * S1))
    assert out[2] == pytest.approx((a * a * S1, a * a * S1))


def test_integral_input_and_output_saturation():
    i = SaturatedIntegral(1.5e-2, T, 5, 150, "eq29")
    sums = []
    for e in (10.0, 10.0, -3.0, 2.0):
        i.step(e)
        sums.append(i.sum_sectors)
    assert sums == [5.0, 10.0, 7.0, 9.0]
    for _ in range(40):
        m = i.step(1000.0)
    assert i.sum_sectors == 150.0
    assert m == pytest.approx(1.5e-2 * T * 150)          # Ki T S3 = 4.5e-3 N m
    i.step(-1000.0)
    assert i.sum_sectors == 145.0                          # eq. (31): reacts at once


def test_integral_per_sample_reading():
    i = SaturatedIntegral(1.5e-2, T, 5, 150, "per_sample")
    for _ in range(30):
        m = i.step(2048.0)
    assert m == pytest.approx(1.5e-2 * 150)               # 2.25 N m


def test_gravity_compensator_holds_the_rigid_linkage():
    """The compensator's torque is the virtual work of the weights per unit crank rotation:
    tau = g sum m_i dy_i/dalpha, here with the joint positions from the law of cosines (no use of
    the kinematics module) and dy/dalpha by central differences."""
    spec = load_spec()
    l1, l2, l3 = (lk.length_m for lk in spec.links)
    d = np.array(spec.pivot_d_m)

    def heights(alpha):
        b = l1 * np.array([math.cos(alpha), math.sin(alpha)])
        bd = d - b
        dist = np.linalg.norm(bd)
        ang = math.atan2(bd[1], bd[0]) + spec.branch * math.acos(
            (l2**2 + dist**2 - l3**2) / (2 * l2 * dist))
        c = b + l2 * np.array([math.cos(ang), math.sin(ang)])
        return np.array([b[1] / 2, (b[1] + c[1]) / 2, (d[1] + c[1]) / 2, b[1], c[1]])

    masses = np.array([spec.crank.mass_kg, spec.coupler.mass_kg, spec.follower.mass_kg,
                       spec.mass_b_kg, spec.mass_c_kg])
    h = 1e-6
    for deg in (0.0, 22.5, 45.0):
        a = math.radians(deg)
        virtual_work = spec.gravity_m_per_s2 * masses @ (heights(a + h) - heights(a - h)) / (2 * h)
        assert gravity_compensation_nm(spec, a) == pytest.approx(virtual_work, rel=1e-7)


def test_moving_average_detrend_by_hand():
    d = MovingAverageDetrender(3)
    d.reset(1.0)
    out = [d.step(c) for c in (1.0, 4.0, 7.0, 7.0, 7.0, 7.0)]
    # windows: [1 1 1] [1 1 1] [1 1 4] [1 4 7] [4 7 7] [7 7 7]
    assert out == pytest.approx([0.0, 3.0, 5.0, 3.0, 1.0, 0.0])


def test_detrend_removes_offset_keeps_oscillation():
    """A sine whose period is the window passes unchanged; a constant offset is removed."""
    n = 35
    k = np.arange(200)
    x = 0.3 + 0.01 * np.sin(2 * np.pi * k / n)
    d = MovingAverageDetrender(n)
    d.reset(x[0])
    online = np.array([d.step(v) for v in x])
    assert online[n:] == pytest.approx(0.01 * np.sin(2 * np.pi * k[n:] / n), abs=1e-12)
    assert detrend_previous_mean(x, n) == pytest.approx(online, abs=1e-12)


def test_vibration_torque_sign():
    assert vibration_torque_nm(12.0, -1, 0.01) == pytest.approx(-0.12)
    assert vibration_torque_nm(60.0, 1, 0.01) == pytest.approx(0.6)


def test_scheme_at_rest_holds_gravity_and_sums_terms_at_step():
    spec = load_spec()
    c = load_controller_config(DEFAULT_SPEC_PATH)
    ctl = PaperController(c, spec)
    ctl.reset(0.0, 0, 0.05, -0.02)
    rest = ctl.step(0.0, 0, 0.0, 0.05, -0.02)
    assert rest.total_nm == pytest.approx(gravity_torque_nm(spec, 0.0))
    assert rest.proportional_nm == rest.derivative_nm == rest.integral_nm == 0.0
    assert rest.vibration_c1_nm == pytest.approx(0.0, abs=1e-14)
    assert rest.vibration_c3_nm == pytest.approx(0.0, abs=1e-14)
    step = ctl.step(2048.0, 0, 0.0, 0.05 + 0.01, -0.02 + 0.001)
    assert step.proportional_nm == pytest.approx(480e-6 * 2048)
    assert step.derivative_nm == pytest.approx(140e-6 * 12e3)             # S1-limited
    assert step.integral_nm == pytest.approx(1.5e-2 * T * 5)             # S2-limited
    assert step.vibration_c1_nm == pytest.approx(-12 * 0.01)
    assert step.vibration_c3_nm == pytest.approx(60 * 0.001)
    parts = (step.proportional_nm + step.derivative_nm + step.integral_nm + step.gravity_nm
             + step.vibration_c1_nm + step.vibration_c3_nm)
    assert step.total_unlimited_nm == pytest.approx(parts)
    assert step.total_nm == step.total_unlimited_nm and not step.saturated


def test_scheme_limits_total_torque():
    ctl = PaperController(replace(load_controller_config(DEFAULT_SPEC_PATH), kp_nm_per_sector=1.0), load_spec())
    ctl.reset(0.0, 0, 0.0, 0.0)
    assert ctl.step(2048.0, 0, 0.0, 0.0, 0.0).total_nm == MOTOR_TORQUE_LIMIT_NM
    assert ctl.step(-2048.0, 0, 0.0, 0.0, 0.0).total_nm == -MOTOR_TORQUE_LIMIT_NM


def _table() -> dict:
    return dict(tomllib.loads(DEFAULT_SPEC_PATH.read_text())["controller"])


@pytest.mark.parametrize("key, value, match", [
    ("kp_nm_per_sector", "big", r"controller\.kp_nm_per_sector.*finite number"),
    ("kd_nm_s_per_sector", -1.0, r"controller\.kd_nm_s_per_sector.*>= 0"),
    ("tc_s", 0.0, r"controller\.tc_s.*positive"),
    ("n_detrend_samples", 3.5, r"controller\.n_detrend_samples.*integer"),
    ("vibration_sign_c1", 2, r"controller\.vibration_sign_c1.*\+1 or -1"),
    ("integral_reading", "ki", r"controller\.integral_reading.*'eq29'"),
    ("kp_gain", 1.0, r"controller\.kp_gain.*unknown field"),
])
def test_bad_controller_values_name_the_field(key, value, match):
    table = _table()
    table[key] = value
    with pytest.raises(SpecError, match=match):
        controller_config_from_table(TableReader(table, "controller", "<test>"))


def test_missing_controller_field_and_table(tmp_path):
    table = _table()
    del table["s3_sectors"]
    with pytest.raises(SpecError, match=r"controller\.s3_sectors.*missing"):
        controller_config_from_table(TableReader(table, "controller", "<test>"))
    bare = tmp_path / "bare.toml"
    bare.write_text('name = "x"\n')
    with pytest.raises(SpecError, match=r"'controller'.*missing"):
        load_controller_config(bare)


def test_controller_toml_alone(tmp_path):
    lines = DEFAULT_SPEC_PATH.read_text().split("[controller]")[1].split("[signals]")[0]
    path = tmp_path / "gains.toml"
    path.write_text("[controller]" + lines.replace("kc3_nm2 = 60", "kc3_nm2 = 30"))
    assert load_controller_config(path).kc3_nm2 == 30.0
