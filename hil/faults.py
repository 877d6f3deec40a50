"""Injected faults: the text a user writes (``follower-stiffness=-10%@1.5``) as frozen data.

Grammar: ``name[=value][@time]``, several separated by commas (or given as several strings);
the time is seconds of rig time (``@1.5``, ``@1.5s``, ``@250ms``), default 0.

Physical faults, applied by :class:`hil.emulated_rig.EmulatedRig` at the first tick starting at
or after their time (each acts on the value in force then, so repeated faults compose):

========================  =====================================================================
``crank-stiffness=P%``    EJ of every element of the link times (1 + P/100), P > -100
``coupler-stiffness=P%``  (likewise ``follower-stiffness``)
``tip-mass=M kg|g``       M added to the lumped mass at C, the follower's tip bearing (a point
                          mass, inertia neglected like the bearings of section 3)
``torque-gain=P%``        the drive's delivered/commanded torque times (1 + P/100), P >= -100
``gauge-bias=Cn:V``       V (1/m, optional unit ``/m``) added to curvature channel C1 or C3
``encoder-glitch=N``      N sectors miscounted: the encoder card's counter is off by N from then
                          on (an incremental counter keeps a lost or spurious pulse for good;
                          it is not a one-sample spike)
========================  =====================================================================

Network faults, parsed here and acted on by the emulator process (:mod:`hil.emulator`; at most
one of each): ``packet-loss=P%`` (each frame dropped with probability P/100), ``delay=D ms|s``
(frames sent D late), ``silence[=D ms|s]`` (the emulator sends no frame for D, default
:data:`DEFAULT_SILENCE_S`; it still receives commands): ``silence@2`` or ``silence=0.3s@2``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Union

from model_builder.errors import TwinError

STIFFNESS_LINKS = ("crank", "coupler", "follower")
GAUGE_CHANNELS = (1, 3)
FAULT_NAMES = tuple(f"{link}-stiffness" for link in STIFFNESS_LINKS) + (
    "tip-mass", "torque-gain", "gauge-bias", "encoder-glitch", "packet-loss", "delay", "silence")

_NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_FAULT = re.compile(r"(?P<name>[a-z-]+)(?:=(?P<value>[^@]*))?(?:@(?P<time>.*))?")
_PERCENT = re.compile(rf"(?P<x>{_NUMBER})%")
_MASS = re.compile(rf"(?P<x>{_NUMBER})\s*(?P<unit>kg|g)")
_DURATION = re.compile(rf"(?P<x>{_NUMBER})\s*(?P<unit>ms|s)")
_TIME = re.compile(rf"(?P<x>{_NUMBER})\s*(?P<unit>ms|s)?")
_BIAS = re.compile(rf"[cC](?P<channel>\d+)\s*:\s*(?P<x>{_NUMBER})\s*(?:1?/m)?")
_INTEGER = re.compile(r"[+-]?\d+")
DEFAULT_SILENCE_S = 0.5
"""How long a ``silence`` without a value lasts (s)."""


class FaultError(TwinError, ValueError):
    """A fault's text cannot be understood.

    Parameters
    ----------
    text : str
        The fault as written.
    problem : str
        What is wrong, in the form "expected ..., got ...".
    """

    def __init__(self, text: str, problem: str) -> None:
        self.text = text
        self.problem = problem
        super().__init__(f"fault {text!r}: {problem}")


@dataclass(frozen=True)
class StiffnessFault:
    """EJ of every element of ``link`` multiplied by ``factor`` from ``at_s`` (s)."""

    link: str
    factor: float
    at_s: float
    text: str


@dataclass(frozen=True)
class TipMassFault:
    """``delta_kg`` added to the lumped mass at C from ``at_s`` (s)."""

    delta_kg: float
    at_s: float
    text: str


@dataclass(frozen=True)
class TorqueGainFault:
    """The drive's torque gain multiplied by ``factor`` from ``at_s`` (s)."""

    factor: float
    at_s: float
    text: str


@dataclass(frozen=True)
class GaugeBiasFault:
    """``bias_per_m`` (1/m) added to curvature channel ``channel`` (1 or 3) from ``at_s``."""

    channel: int
    bias_per_m: float
    at_s: float
    text: str


@dataclass(frozen=True)
class EncoderGlitchFault:
    """The encoder counter off by ``sectors`` from ``at_s`` (s) on."""

    sectors: int
    at_s: float
    text: str


@dataclass(frozen=True)
class PacketLossFault:
    """Each frame dropped with probability ``fraction`` from ``at_s`` (s)."""

    fraction: float
    at_s: float
    text: str


@dataclass(frozen=True)
class DelayFault:
    """Frames sent ``delay_s`` late from ``at_s`` (s)."""

    delay_s: float
    at_s: float
    text: str


@dataclass(frozen=True)
class SilenceFault:
    """No frame sent for ``duration_s`` (s) from ``at_s`` (s)."""

    duration_s: float
    at_s: float
    text: str

    @property
    def until_s(self) -> float:
        """When frames are sent again (s)."""
        return self.at_s + self.duration_s


PhysicalFault = Union[StiffnessFault, TipMassFault, TorqueGainFault, GaugeBiasFault,
                      EncoderGlitchFault]
NetworkFault = Union[PacketLossFault, DelayFault, SilenceFault]
Fault = Union[PhysicalFault, NetworkFault]


@dataclass(frozen=True)
class FaultPlan:
    """Every fault of a run.

    Attributes
    ----------
    physical : tuple
        Physical faults in the order they act (by time; as written for equal times).
    packet_loss, delay, silence
        The network faults, or None.
    """

    physical: tuple[PhysicalFault, ...] = ()
    packet_loss: PacketLossFault | None = None
    delay: DelayFault | None = None
    silence: SilenceFault | None = None

    @property
    def texts(self) -> tuple[str, ...]:
        """Every fault as written."""
        network = (self.packet_loss, self.delay, self.silence)
        return tuple(f.text for f in (*self.physical, *network) if f is not None)


NO_FAULTS = FaultPlan()


def parse_faults(texts: str | Iterable[str]) -> FaultPlan:
    """Parse faults written as ``name[=value][@time]``, comma-separated or one per string.

    Raises
    ------
    FaultError
        Naming the first fault that cannot be understood, or a network fault given twice.
    """
    items = [texts] if isinstance(texts, str) else list(texts)
    pieces = []
    for item in items:
        if not item.strip():
            continue
        for piece in item.split(","):
            if not piece.strip():
                raise FaultError(item, "expected a fault between every two commas, got an "
                                 "empty one")
            pieces.append(piece.strip())
    physical: list[PhysicalFault] = []
    network: dict[type, NetworkFault] = {}
    for piece in pieces:
        fault = parse_fault(piece)
        if isinstance(fault, (PacketLossFault, DelayFault, SilenceFault)):
            if type(fault) in network:
                raise FaultError(piece, f"expected one fault of this kind per run, already "
                                 f"got {network[type(fault)].text!r}")
            network[type(fault)] = fault
        else:
            physical.append(fault)
    return FaultPlan(tuple(sorted(physical, key=lambda f: f.at_s)),
                     network.get(PacketLossFault), network.get(DelayFault),
                     network.get(SilenceFault))


def parse_fault(text: str) -> Fault:
    """One fault from its text (see the module docstring).

    Raises
    ------
    FaultError
        Naming ``text``: an unknown name, a missing, superfluous or malformed value, a value out
        of range, or a bad time.
    """
    match = _FAULT.fullmatch(text.strip())
    if match is None:
        raise FaultError(text, "expected name[=value][@time], e.g. 'follower-stiffness=-10%@1.5'")
    name, value, time = match["name"], match["value"], match["time"]
    if name not in FAULT_NAMES:
        raise FaultError(text, f"expected a fault name among {', '.join(FAULT_NAMES)}, "
                         f"got {name!r}")
    at_s = _time_s(text, time)
    if name == "silence":
        if value is None:
            return SilenceFault(DEFAULT_SILENCE_S, at_s, text)
        m = _DURATION.fullmatch(value.strip())
        if m is None or not _finite(text, m["x"]) > 0.0:
            raise FaultError(text, f"expected a duration > 0 with its unit (ms or s), e.g. "
                             f"silence=0.3s@2, got {value!r}")
        return SilenceFault(float(m["x"]) * (1e-3 if m["unit"] == "ms" else 1.0), at_s, text)
    if value is None or not value.strip():
        raise FaultError(text, f"expected a value: {name}=...")
    value = value.strip()
    if name.endswith("-stiffness"):
        factor = _factor(text, value)
        if factor <= 0.0:
            raise FaultError(text, f"expected a change above -100 %, got {value!r}")
        return StiffnessFault(name.removesuffix("-stiffness"), factor, at_s, text)
    if name == "torque-gain":
        factor = _factor(text, value)
        if factor < 0.0:
            raise FaultError(text, f"expected a change of at least -100 %, got {value!r}")
        return TorqueGainFault(factor, at_s, text)
    if name == "tip-mass":
        m = _MASS.fullmatch(value)
        if m is None:
            raise FaultError(text, f"expected a mass with its unit (kg or g), e.g. +0.05kg, "
                             f"got {value!r}")
        return TipMassFault(_finite(text, m["x"]) * (1e-3 if m["unit"] == "g" else 1.0), at_s,
                            text)
    if name == "gauge-bias":
        m = _BIAS.fullmatch(value)
        if m is None:
            raise FaultError(text, f"expected channel:curvature (1/m), e.g. C3:+0.02, "
                             f"got {value!r}")
        channel = int(m["channel"])
        if channel not in GAUGE_CHANNELS:
            raise FaultError(text, f"expected channel C1 or C3 (the rig's gauges), "
                             f"got C{channel}")
        return GaugeBiasFault(channel, _finite(text, m["x"]), at_s, text)
    if name == "encoder-glitch":
        if _INTEGER.fullmatch(value) is None or int(value) == 0:
            raise FaultError(text, f"expected a non-zero whole number of sectors, got {value!r}")
        return EncoderGlitchFault(int(value), at_s, text)
    if name == "packet-loss":
        fraction = _percent(text, value) / 100.0
        if not 0.0 <= fraction <= 1.0:
            raise FaultError(text, f"expected a loss in [0, 100] %, got {value!r}")
        return PacketLossFault(fraction, at_s, text)
    m = _DURATION.fullmatch(value)
    if m is None or _finite(text, m["x"]) < 0.0:
        raise FaultError(text, f"expected a delay >= 0 with its unit (ms or s), e.g. 3ms, "
                         f"got {value!r}")
    return DelayFault(float(m["x"]) * (1e-3 if m["unit"] == "ms" else 1.0), at_s, text)


def check_tip_mass(plan: FaultPlan, mass_c_kg: float) -> None:
    """Refuse tip-mass faults that would make the mass at C (``mass_c_kg`` before any) negative.

    Raises
    ------
    FaultError
        Naming the first fault after which the mass would be negative.
    """
    mass = mass_c_kg
    for fault in plan.physical:
        if isinstance(fault, TipMassFault):
            mass += fault.delta_kg
            if mass < 0.0:
                raise FaultError(fault.text, f"expected the mass at C to stay >= 0 kg, "
                                 f"got {mass:.4g} kg")


def _finite(text: str, number: str) -> float:
    x = float(number)
    if not math.isfinite(x):
        raise FaultError(text, f"expected a finite number, got {number!r}")
    return x


def _percent(text: str, value: str) -> float:
    m = _PERCENT.fullmatch(value)
    if m is None:
        raise FaultError(text, f"expected a percentage, e.g. -10%, got {value!r}")
    return _finite(text, m["x"])


def _factor(text: str, value: str) -> float:
    """The factor 1 + P/100 of a relative change written ``P%``."""
    return 1.0 + _percent(text, value) / 100.0


def _time_s(text: str, time: str | None) -> float:
    """The fault's time (s) from ``@...``; 0 when not given."""
    if time is None:
        return 0.0
    m = _TIME.fullmatch(time.strip())
    if m is None:
        raise FaultError(text, f"expected a time after '@' in s or ms, e.g. @1.5 or @250ms, "
                         f"got {time!r}")
    at_s = _finite(text, m["x"]) * (1e-3 if m["unit"] == "ms" else 1.0)
    if at_s < 0.0:
        raise FaultError(text, f"expected a time >= 0, got {time!r}")
    return at_s
