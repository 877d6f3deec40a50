"""The sensor and actuator chain: quantisation, the wrapping counter, the drive filter, ADC, DAC."""

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from hil.sensors import SimulatedSensors
from hil.signals import (LOWPASS_DISCRETISATIONS, SensorFrame, adc_to_curvature,
                         curvature_to_adc, dac_to_torque, dac_to_volts, decode_sensors,
                         encode_sensors, encoder_count, encoder_sectors, load_signal_config,
                         lowpass_coefficients, lowpass_step, signal_config_from_table,
                         torque_to_dac, unwrap_count)
from model_builder.errors import SpecError
from model_builder.tables import TableReader
from model_builder.plant import Measurement
from model_builder.spec import DEFAULT_SPEC_PATH

CFG = load_signal_config(DEFAULT_SPEC_PATH)
T, W = 2e-3, 250.0


def test_encoder_resolution_and_rounding():
    assert CFG.sector_deg == pytest.approx(2.197e-2, abs=5e-6)
    assert encoder_sectors(math.radians(45.0), CFG) == 2048
    sector = 2 * math.pi / 2**14
    assert encoder_sectors(0.6 * sector, CFG) == 1
    assert encoder_sectors(0.4 * sector, CFG) == 0
    assert encoder_sectors(-0.6 * sector, CFG) == -1
    assert encoder_sectors(-1e-15, CFG) == 0


def test_counter_wraps_and_unwraps_both_ways():
    cfg = replace(CFG, counter_at_start=2**24 - 3)
    sectors = [0, 1, 2, 3, 4, 5, 2, -1, -4, 100_000, -2_000_000]
    counts = [encoder_count(s, cfg) for s in sectors]
    assert counts[:6] == [2**24 - 3, 2**24 - 2, 2**24 - 1, 0, 1, 2]
    assert all(0 <= c < 2**24 for c in counts)
    unwrapped, prev = [], 0
    for c in counts:
        prev = unwrap_count(c, prev, cfg)
        unwrapped.append(prev)
    assert unwrapped == sectors


def test_unwrap_takes_the_shortest_way():
    """A jump of more than half the counter range is read as the other way round."""
    half = 2**23
    assert unwrap_count(encoder_count(half - 1, CFG), 0, CFG) == half - 1
    assert unwrap_count(encoder_count(half + 1, CFG), 0, CFG) == -(half - 1)


@pytest.mark.parametrize("method", LOWPASS_DISCRETISATIONS)
def test_lowpass_unit_dc_gain(method):
    c = lowpass_coefficients(W, T, method)
    assert (c.b0 + c.b1) / (1 - c.a) == pytest.approx(1.0)


def test_lowpass_zoh_is_exact_for_a_held_step():
    """Input held at 1 from t = 0: y(kT) = 1 - exp(-w k T)."""
    c = lowpass_coefficients(W, T, "zoh")
    y, ys = 0.0, []
    for _ in range(20):
        y = lowpass_step(c, y, 1.0, 1.0)
        ys.append(y)
    k = np.arange(1, 21)
    assert ys == pytest.approx(1 - np.exp(-W * k * T))


def test_lowpass_foh_is_exact_for_a_ramp():
    """x = t from rest: y(t) = t - (1 - exp(-w t)) / w at every sample."""
    c = lowpass_coefficients(W, T, "foh")
    y, x_prev, ys = 0.0, 0.0, []
    k = np.arange(1, 40)
    for x in k * T:
        y = lowpass_step(c, y, x_prev, x)
        x_prev = x
        ys.append(y)
    t = k * T
    assert ys == pytest.approx(t - (1 - np.exp(-W * t)) / W, rel=1e-12)


def test_adc_codes_are_symmetric_and_clip():
    assert CFG.curvature_lsb_per_m(1) == pytest.approx(0.5 / 2048)     # 2.44e-4 1/m
    assert CFG.curvature_lsb_per_m(3) == pytest.approx(0.1 / 2048)     # 4.88e-5 1/m
    for ch in (1, 3):
        codes = range(-2048, 2048)
        assert [curvature_to_adc(adc_to_curvature(c, ch, CFG), ch, CFG) for c in codes] == list(
            codes)
        assert curvature_to_adc(10.0, ch, CFG) == 2047
        assert curvature_to_adc(-10.0, ch, CFG) == -2048
    assert curvature_to_adc(0.25, 1, CFG) == 1024
    assert adc_to_curvature(curvature_to_adc(-0.2079, 1, CFG), 1, CFG) == pytest.approx(
        -0.2079, abs=0.5 * CFG.curvature_lsb_per_m(1))


def test_dac_10v_is_11nm():
    assert dac_to_volts(torque_to_dac(5.5, CFG), CFG) == pytest.approx(5.0)
    assert dac_to_torque(torque_to_dac(5.5, CFG), CFG) == pytest.approx(5.5)
    assert torque_to_dac(11.0, CFG) == 2047 and torque_to_dac(-11.0, CFG) == -2048
    assert dac_to_torque(-2048, CFG) == pytest.approx(-11.0)
    assert CFG.torque_lsb_nm == pytest.approx(11.0 / 2048)
    codes = range(-2048, 2048)
    assert [torque_to_dac(dac_to_torque(c, CFG), CFG) for c in codes] == list(codes)


def test_frame_round_trip():
    frame = encode_sensors(math.radians(30.0), -0.1, 0.02, CFG)
    assert isinstance(frame, SensorFrame)
    sensed = decode_sensors(frame, 0, CFG)
    assert sensed.sectors == round(30 / 360 * 2**14)
    assert sensed.alpha_rad == pytest.approx(math.radians(30.0), abs=math.pi / 2**14)
    assert sensed.c1_per_m == pytest.approx(-0.1, abs=CFG.curvature_lsb_per_m(1))
    assert sensed.c3_per_m == pytest.approx(0.02, abs=CFG.curvature_lsb_per_m(3))
    assert encode_sensors(sensed.alpha_rad, sensed.c1_per_m, sensed.c3_per_m, CFG) == frame


def test_simulated_sensors_filter_before_quantising():
    s = SimulatedSensors(CFG, T)
    rest = s.reset(Measurement(0.0, 0.0, 0.0, 0.0, 0.0))
    assert s.read(Measurement(0.0, 0.0, 0.0, 0.0, 0.0)) == rest
    s.read(Measurement(T, 0.1, 0.0, 0.0, 0.0))
    c = lowpass_coefficients(W, T, "foh")
    assert s.drive_alpha_rad == pytest.approx(c.b0 * 0.1)          # 0.213 of the new sample
    assert s.read(Measurement(2 * T, 0.1, 0.0, 0.0, 0.0)).encoder_count == encoder_sectors(
        c.a * c.b0 * 0.1 + (c.b0 + c.b1) * 0.1, CFG)


def _table() -> dict:
    return dict(tomllib.loads(DEFAULT_SPEC_PATH.read_text())["signals"])


@pytest.mark.parametrize("key, value, match", [
    ("adc_bits", 12.0, r"signals\.adc_bits.*integer"),
    ("c1_full_scale_per_m", 0.0, r"signals\.c1_full_scale_per_m.*positive"),
    ("counter_at_start", 2**24, r"signals\.counter_at_start.*< 2\^24"),
    ("lowpass_discretisation", "exact", r"signals\.lowpass_discretisation.*'foh'"),
    ("volts", 1.0, r"signals\.volts.*unknown field"),
])
def test_bad_signal_values_name_the_field(key, value, match):
    table = _table()
    table[key] = value
    with pytest.raises(SpecError, match=match):
        signal_config_from_table(TableReader(table, "signals", "<test>"))
