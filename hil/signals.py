"""The rig's sensor and actuator chain, the one place it is modelled (section 5 of [Trevisani 2003]).

What crosses the wire is what the rig's cards see:

- **encoder**: the drive emulates an incremental encoder of 2^14 sectors per revolution
  (2.197e-2 deg, ``[signals].encoder_sectors_per_rev``), counted by a 24-bit card whose counter
  wraps; the controller side unwraps it.  The controller works in these sectors.
- **drive low-pass**: the drive's position feedback passes a first-order low-pass at 250 rad/s
  (section 6).  It sits *before* the quantisation: the drive filters its own high-resolution
  position and then emits encoder pulses, so the wire carries whole sectors.  It runs
  continuously in the drive while the loop sees the angle only every T; it is discretised as
  ramp-invariant (first-order hold: exact when the angle is linear between samples) by default;
  zero-order hold (the angle held over each sample: a spurious T/2 lag) and Tustin are options.
- **strain gauges**: curvature -> carrier amplifier -> +-10 V -> 12-bit bipolar ADC counts, with a
  full-scale curvature per channel.
- **DAC**: 12-bit bipolar code -> +-10 V -> drive torque, +-10 V <-> +-11 N m.

Pure functions and one frozen configuration; every encode has its decode.  The arithmetic of
each conversion is a compiled function on plain numbers (``*_k``), called by the functions on a
:class:`SignalConfig` here and, through :func:`sense_k` and :func:`actuate_k`, by the compiled
simulation loop: the chain exists once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from model_builder.errors import ArgumentError, SpecError
from model_builder.jit import njit
from model_builder.tables import TableReader, read_toml

LOWPASS_DISCRETISATIONS = ("foh", "zoh", "tustin", "none")


@dataclass(frozen=True)
class SignalConfig:
    """The rig's signal chain (section 5), from the spec's ``[signals]`` table.

    Attributes
    ----------
    encoder_sectors_per_rev : int
        Resolution of the encoder the drive emulates (2^14 = 16384 sectors per revolution).
    counter_bits : int
        Width of the encoder card's counter (24); it wraps modulo 2^bits.
    counter_at_start : int
        Counter value at alpha = 0 (arbitrary on a rig; lets tests put the wrap anywhere).
    lowpass_rad_per_s : float
        Cut-off of the drive's first-order low-pass on the position feedback (rad/s).
    lowpass_discretisation : {"foh", "zoh", "tustin", "none"}
        How that continuous filter is sampled at the loop's T ("none": no filter).
    adc_bits : int
        ADC resolution (12), bipolar two's-complement codes.
    adc_full_scale_v : float
        ADC input range +-V.
    c1_full_scale_per_m, c3_full_scale_per_m : float
        Curvature (1/m) that the strain amplifier maps to +full scale, per channel.
    dac_bits : int
        DAC resolution (12), bipolar codes.
    dac_full_scale_v : float
        DAC output range +-V.
    dac_full_scale_nm : float
        Drive torque (N m) at +full-scale voltage.
    source : str
        Where the table was read from.
    """

    encoder_sectors_per_rev: int
    counter_bits: int
    counter_at_start: int
    lowpass_rad_per_s: float
    lowpass_discretisation: str
    adc_bits: int
    adc_full_scale_v: float
    c1_full_scale_per_m: float
    c3_full_scale_per_m: float
    dac_bits: int
    dac_full_scale_v: float
    dac_full_scale_nm: float
    source: str = "<memory>"

    @property
    def sector_deg(self) -> float:
        """Encoder resolution (deg)."""
        return 360.0 / self.encoder_sectors_per_rev

    def curvature_lsb_per_m(self, channel: int) -> float:
        """ADC resolution in curvature (1/m per count) of channel 1 or 3."""
        return self.full_scale_per_m(channel) / 2 ** (self.adc_bits - 1)

    def full_scale_per_m(self, channel: int) -> float:
        if channel == 1:
            return self.c1_full_scale_per_m
        if channel == 3:
            return self.c3_full_scale_per_m
        raise ArgumentError("channel", f"expected 1 or 3 (the rig's gauges), got {channel!r}")

    @property
    def torque_lsb_nm(self) -> float:
        """DAC resolution in torque (N m per code)."""
        return self.dac_full_scale_nm / 2 ** (self.dac_bits - 1)


SIGNAL_FIELDS = [f.name for f in fields(SignalConfig) if f.name != "source"]


def load_signal_config(path: str | Path) -> SignalConfig:
    """Read the ``[signals]`` table of ``path`` (a spec, or a file holding only that table).

    Raises
    ------
    SpecError
        Naming the field, e.g. ``signals.adc_bits``, or the missing table.
    """
    data, source = read_toml(path)
    if "signals" not in data:
        raise SpecError("signals", "is missing (expected a table)", source)
    return signal_config_from_table(TableReader(data["signals"], "signals", source))


def signal_config_from_table(r: TableReader) -> SignalConfig:
    """Build a checked :class:`SignalConfig` from the reader of a ``[signals]`` table."""
    r.only(SIGNAL_FIELDS)
    bits = r.integer("counter_bits", minimum=16, maximum=32)
    start = r.integer("counter_at_start", minimum=0)
    if start >= 2**bits:
        raise r.error("counter_at_start", f"expected < 2^{bits}, got {start}")
    return SignalConfig(
        encoder_sectors_per_rev=r.integer("encoder_sectors_per_rev", minimum=4,
                                          maximum=2**bits // 4),
        counter_bits=bits,
        counter_at_start=start,
        lowpass_rad_per_s=r.number("lowpass_rad_per_s", positive=True),
        lowpass_discretisation=r.choice("lowpass_discretisation", LOWPASS_DISCRETISATIONS),
        adc_bits=r.integer("adc_bits", minimum=2, maximum=24),
        adc_full_scale_v=r.number("adc_full_scale_v", positive=True),
        c1_full_scale_per_m=r.number("c1_full_scale_per_m", positive=True),
        c3_full_scale_per_m=r.number("c3_full_scale_per_m", positive=True),
        dac_bits=r.integer("dac_bits", minimum=2, maximum=24),
        dac_full_scale_v=r.number("dac_full_scale_v", positive=True),
        dac_full_scale_nm=r.number("dac_full_scale_nm", positive=True),
        source=r.source,
    )


# --- encoder -----------------------------------------------------------------------------------

def rad_to_sectors(angle_rad: float, cfg: SignalConfig) -> float:
    """Crank angle (rad) in encoder sectors, not rounded."""
    return angle_rad * cfg.encoder_sectors_per_rev / (2.0 * math.pi)


def sectors_to_rad(sectors: float, cfg: SignalConfig) -> float:
    """Encoder sectors as an angle in rad."""
    return sectors * (2.0 * math.pi) / cfg.encoder_sectors_per_rev


@njit
def encoder_sectors_k(alpha_rad, sectors_per_rev):
    """Whole encoder sectors of a crank angle (rad): rounded half to even, like ``round``."""
    return round(alpha_rad * sectors_per_rev / (2.0 * math.pi))


@njit
def encoder_count_k(sectors, counter_at_start, span):
    """The wrapping counter (0 .. span - 1) of an unwrapped sector count."""
    return (sectors + counter_at_start) % span


@njit
def unwrap_count_k(count, previous_sectors, counter_at_start, span):
    """Unwrapped sectors from a counter value, the shortest way from the previous ones."""
    delta = (count - encoder_count_k(previous_sectors, counter_at_start, span)) % span
    if delta >= span // 2:
        delta -= span
    return previous_sectors + delta


def encoder_sectors(alpha_rad: float, cfg: SignalConfig) -> int:
    """Whole encoder sectors of a crank angle (the angle rounded to the nearest sector)."""
    return int(encoder_sectors_k(float(alpha_rad), cfg.encoder_sectors_per_rev))


def encoder_count(sectors: int, cfg: SignalConfig) -> int:
    """The wrapping counter's value (0 .. 2^bits - 1) for an unwrapped sector count."""
    return int(encoder_count_k(int(sectors), cfg.counter_at_start, 2**cfg.counter_bits))


def unwrap_count(count: int, previous_sectors: int, cfg: SignalConfig) -> int:
    """Unwrapped sectors from a counter value, taking the shortest way from the previous ones.

    Correct while the crank moves less than half the counter's range (2^23 sectors = 512 rev)
    between two samples.
    """
    return int(unwrap_count_k(int(count), int(previous_sectors), cfg.counter_at_start,
                              2**cfg.counter_bits))


# --- drive low-pass ----------------------------------------------------------------------------

@dataclass(frozen=True)
class LowpassCoefficients:
    """y_k = a y_{k-1} + b0 x_k + b1 x_{k-1}: a first-order low-pass sampled at T."""

    a: float
    b0: float
    b1: float


def lowpass_coefficients(cutoff_rad_per_s: float, sampling_time_s: float, method: str
                         ) -> LowpassCoefficients:
    """Discretise 1 / (1 + s/w) at T.

    ``"foh"``: ramp-invariant, exact for x linear between samples; ``"zoh"``: step-invariant,
    exact for x held between samples (so it lags by about T/2 on a smooth x); ``"tustin"``:
    bilinear; ``"none"``: y = x.  All have unit gain at DC.
    """
    if method == "none":
        return LowpassCoefficients(0.0, 1.0, 0.0)
    wt = cutoff_rad_per_s * sampling_time_s
    a = math.exp(-wt)
    if method == "foh":
        g = (1.0 - a) / wt
        return LowpassCoefficients(a, 1.0 - g, g - a)
    if method == "zoh":
        return LowpassCoefficients(a, 0.0, 1.0 - a)
    if method == "tustin":
        return LowpassCoefficients((2.0 - wt) / (2.0 + wt), wt / (2.0 + wt), wt / (2.0 + wt))
    raise ArgumentError("method", f"expected one of {LOWPASS_DISCRETISATIONS}, got {method!r}")


@njit
def lowpass_k(a, b0, b1, y_prev, x_prev, x):
    """y_k = a y_{k-1} + b0 x_k + b1 x_{k-1}."""
    return a * y_prev + b0 * x + b1 * x_prev


def lowpass_step(c: LowpassCoefficients, y_prev: float, x_prev: float, x: float) -> float:
    """One sample of the discretised low-pass."""
    return float(lowpass_k(c.a, c.b0, c.b1, float(y_prev), float(x_prev), float(x)))


# --- ADC and DAC ---------------------------------------------------------------------------------

@njit
def to_code_k(value, full_scale, bits):
    """Bipolar two's-complement code of ``value`` on a +-``full_scale`` converter, clipped."""
    half = 2 ** (bits - 1)
    code = round(value / full_scale * half)
    return max(-half, min(half - 1, code))


@njit
def code_to_value_k(code, full_scale, bits):
    """The value (same unit as ``full_scale``) of a bipolar code."""
    return code * full_scale / 2 ** (bits - 1)


@njit
def curvature_to_adc_k(curvature_per_m, full_scale_per_m, adc_full_scale_v, adc_bits):
    """ADC code of a curvature (1/m) on a channel of full scale ``full_scale_per_m``."""
    return to_code_k(curvature_per_m / full_scale_per_m * adc_full_scale_v, adc_full_scale_v,
                     adc_bits)


@njit
def adc_to_curvature_k(code, full_scale_per_m, adc_full_scale_v, adc_bits):
    """Curvature (1/m) of an ADC code."""
    return code_to_value_k(code, adc_full_scale_v, adc_bits) / adc_full_scale_v \
        * full_scale_per_m


@njit
def torque_to_dac_k(torque_nm, dac_full_scale_nm, dac_full_scale_v, dac_bits):
    """DAC code commanding a torque (N m)."""
    return to_code_k(torque_nm / dac_full_scale_nm * dac_full_scale_v, dac_full_scale_v,
                     dac_bits)


@njit
def dac_to_torque_k(code, dac_full_scale_nm, dac_full_scale_v, dac_bits):
    """Torque (N m) the drive delivers for a DAC code (constant volts-to-torque ratio)."""
    return code_to_value_k(code, dac_full_scale_v, dac_bits) / dac_full_scale_v \
        * dac_full_scale_nm


def volts_to_adc(volts: float, cfg: SignalConfig) -> int:
    """12-bit bipolar ADC code of a voltage (clipped at the rails)."""
    return int(to_code_k(float(volts), cfg.adc_full_scale_v, cfg.adc_bits))


def adc_to_volts(code: int, cfg: SignalConfig) -> float:
    return float(code_to_value_k(int(code), cfg.adc_full_scale_v, cfg.adc_bits))


def curvature_to_adc(curvature_per_m: float, channel: int, cfg: SignalConfig) -> int:
    """ADC code of a curvature (1/m) on strain-gauge channel 1 or 3."""
    return int(curvature_to_adc_k(float(curvature_per_m), cfg.full_scale_per_m(channel),
                                  cfg.adc_full_scale_v, cfg.adc_bits))


def adc_to_curvature(code: int, channel: int, cfg: SignalConfig) -> float:
    """Curvature (1/m) of an ADC code on channel 1 or 3."""
    return float(adc_to_curvature_k(int(code), cfg.full_scale_per_m(channel),
                                    cfg.adc_full_scale_v, cfg.adc_bits))


def torque_to_dac(torque_nm: float, cfg: SignalConfig) -> int:
    """DAC code commanding a torque (N m), +-10 V <-> +-11 N m, clipped at the rails."""
    return int(torque_to_dac_k(float(torque_nm), cfg.dac_full_scale_nm, cfg.dac_full_scale_v,
                               cfg.dac_bits))


def dac_to_volts(code: int, cfg: SignalConfig) -> float:
    return float(code_to_value_k(int(code), cfg.dac_full_scale_v, cfg.dac_bits))


def volts_to_torque(volts: float, cfg: SignalConfig) -> float:
    """Torque (N m) the drive delivers for an input voltage (constant ratio, section 6)."""
    return volts / cfg.dac_full_scale_v * cfg.dac_full_scale_nm


def dac_to_torque(code: int, cfg: SignalConfig) -> float:
    """Torque (N m) that a DAC code makes the drive deliver."""
    return float(dac_to_torque_k(int(code), cfg.dac_full_scale_nm, cfg.dac_full_scale_v,
                                 cfg.dac_bits))


# --- frames --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SensorFrame:
    """One sample as the rig's cards read it: raw counter and ADC codes."""

    encoder_count: int
    adc_c1: int
    adc_c3: int


@dataclass(frozen=True)
class DecodedSensors:
    """A :class:`SensorFrame` in controller units: unwrapped sectors, rad, 1/m."""

    sectors: int
    alpha_rad: float
    c1_per_m: float
    c3_per_m: float


def encode_sensors(drive_alpha_rad: float, c1_per_m: float, c3_per_m: float,
                   cfg: SignalConfig) -> SensorFrame:
    """The frame the cards read for the drive's (filtered) angle and the two curvatures."""
    return SensorFrame(encoder_count(encoder_sectors(drive_alpha_rad, cfg), cfg),
                       curvature_to_adc(c1_per_m, 1, cfg), curvature_to_adc(c3_per_m, 3, cfg))


def decode_sensors(frame: SensorFrame, previous_sectors: int, cfg: SignalConfig
                   ) -> DecodedSensors:
    """Controller-side decoding: unwrap the counter, convert the ADC codes."""
    sectors = unwrap_count(frame.encoder_count, previous_sectors, cfg)
    return DecodedSensors(sectors, sectors_to_rad(sectors, cfg),
                          adc_to_curvature(frame.adc_c1, 1, cfg),
                          adc_to_curvature(frame.adc_c3, 3, cfg))


def warm_host_chain(cfg: SignalConfig) -> None:
    """Run the host's side of the chain once (decode a frame, a torque to a code and back), so
    its kernels are compiled, or read from numba's cache, before a rig session opens.

    Cold, they take 0.5-1 s on this machine at the first frame: a real drive's 20 ms watchdog
    would trip on the first answer, and a lockstep rig would tick on without it.
    """
    decode_sensors(SensorFrame(cfg.counter_at_start, 0, 0), 0, cfg)
    dac_to_torque(torque_to_dac(0.0, cfg), cfg)


# --- the whole chain, compiled ------------------------------------------------------------------

(C_SPR, C_START, C_SPAN, C_LP_A, C_LP_B0, C_LP_B1, C_ADC_BITS, C_ADC_V, C_C1_FS, C_C3_FS,
 C_DAC_BITS, C_DAC_V, C_DAC_NM) = range(13)
# State of the simulated chain: the drive filter's input and output (rad), the unwrapped sectors.
D_IN, D_OUT, D_SECTORS = range(3)
# Slots of one sensed sample: drive angle (rad), counter, ADC codes, sectors, alpha (rad), C1, C3.
(O_DRIVE, O_COUNT, O_ADC1, O_ADC3, O_SECTORS, O_ALPHA, O_C1, O_C3) = range(8)


def chain_parameters(cfg: SignalConfig, sampling_time_s: float) -> np.ndarray:
    """The chain's parameter array (``C_*`` slots) with the drive low-pass sampled at T."""
    lp = lowpass_coefficients(cfg.lowpass_rad_per_s, sampling_time_s, cfg.lowpass_discretisation)
    return np.array([cfg.encoder_sectors_per_rev, cfg.counter_at_start, 2**cfg.counter_bits,
                     lp.a, lp.b0, lp.b1, cfg.adc_bits, cfg.adc_full_scale_v,
                     cfg.c1_full_scale_per_m, cfg.c3_full_scale_per_m, cfg.dac_bits,
                     cfg.dac_full_scale_v, cfg.dac_full_scale_nm], dtype=float)


@njit
def cards_k(cp, drive_alpha_rad, c1, c3, out):
    """What the cards read for the drive's angle and two curvatures: out[O_COUNT:O_ADC3 + 1]."""
    start, span = int(cp[C_START]), int(cp[C_SPAN])
    out[O_DRIVE] = drive_alpha_rad
    out[O_COUNT] = encoder_count_k(encoder_sectors_k(drive_alpha_rad, cp[C_SPR]), start, span)
    bits = int(cp[C_ADC_BITS])
    out[O_ADC1] = curvature_to_adc_k(c1, cp[C_C1_FS], cp[C_ADC_V], bits)
    out[O_ADC3] = curvature_to_adc_k(c3, cp[C_C3_FS], cp[C_ADC_V], bits)


@njit
def decode_k(cp, count, adc1, adc3, previous_sectors, out):
    """Controller-side decoding of a frame into out[O_SECTORS:O_C3 + 1]."""
    sectors = unwrap_count_k(count, previous_sectors, int(cp[C_START]), int(cp[C_SPAN]))
    bits = int(cp[C_ADC_BITS])
    out[O_SECTORS] = sectors
    out[O_ALPHA] = sectors * (2.0 * math.pi) / cp[C_SPR]
    out[O_C1] = adc_to_curvature_k(adc1, cp[C_C1_FS], cp[C_ADC_V], bits)
    out[O_C3] = adc_to_curvature_k(adc3, cp[C_C3_FS], cp[C_ADC_V], bits)
    return sectors


@njit
def drive_filter_k(cp, ds, alpha_rad):
    """One interval of the drive's low-pass, its input ramping to ``alpha_rad``; the output."""
    ds[D_OUT] = lowpass_k(cp[C_LP_A], cp[C_LP_B0], cp[C_LP_B1], ds[D_OUT], ds[D_IN], alpha_rad)
    ds[D_IN] = alpha_rad
    return ds[D_OUT]


@njit
def sense_k(cp, ds, alpha_rad, c1, c3, out):
    """A simulated plant's sample through the whole chain: drive filter, cards, decoding.

    ``ds`` is the chain's state (``D_*``); fills every ``O_*`` slot of ``out``.
    """
    drive = drive_filter_k(cp, ds, alpha_rad)
    cards_k(cp, drive, c1, c3, out)
    ds[D_SECTORS] = decode_k(cp, int(out[O_COUNT]), int(out[O_ADC1]), int(out[O_ADC3]),
                             int(ds[D_SECTORS]), out)


@njit
def actuate_k(cp, torque_nm):
    """(DAC code, delivered torque N m) of a commanded torque."""
    bits = int(cp[C_DAC_BITS])
    code = torque_to_dac_k(torque_nm, cp[C_DAC_NM], cp[C_DAC_V], bits)
    return code, dac_to_torque_k(code, cp[C_DAC_NM], cp[C_DAC_V], bits)
