"""The rig wire protocol, version 1: the datagrams, their layouts, encoders and checked decoders.

The specification is ``docs/protocol.md`` (byte by byte); this module implements its sections 1-4
and nothing else.  Pure: no sockets, no threads, no clocks (callers put their clocks into the
messages).

- :class:`Frame` (rig -> host, one per tick) and :class:`Command` (host -> rig) with
  :func:`encode_frame` / :func:`decode_frame` and :func:`encode_command` / :func:`decode_command`.
  Decoders never raise on bad bytes: they return a :class:`Reject` with a reason from
  :data:`REJECT_REASONS`.  Encoders raise :class:`MessageRangeError` on a field out of range.
- Authentication takes any :class:`MessageKey`; :class:`hil.endpoints.AuthKey` is the one keys
  are loaded as.  Replay protection is :mod:`hil.replay`, endpoints and keys :mod:`hil.endpoints`.
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Protocol

from model_builder.errors import SpecError, TwinError

from hil.signals import SignalConfig

MAGIC = b"FB"
VERSION = 1
FRAME_TYPE = 1
COMMAND_TYPE = 2
AUTHENTICATED = 0x01
"""Incompatibility flag bit 0: a 32-byte HMAC-SHA256 follows the payload."""
HEADER_BYTES = 18
MAC_BYTES = 32
CRC_BYTES = 4
MAX_DATAGRAM_BYTES = 128
COUNTER_BITS = 24
ADC_BITS = 12
DAC_BITS = 12

REJECT_REASONS = ("size", "magic", "version", "type", "flags", "crc", "unauthenticated", "auth",
                  "range", "duplicate", "stale", "out_of_order", "clock-jump", "source")
"""Every reason a datagram is refused for; the meaning of each is in docs/protocol.md, section 4."""


class ProtocolError(TwinError):
    """Root of the protocol's errors."""


class MessageRangeError(ProtocolError):
    """A message to encode has a field outside its range (docs/protocol.md, sections 1.2-1.3)."""


class MessageKey(Protocol):
    """What the codec needs of a key: a 32-byte MAC and its constant-time check."""

    def mac(self, data: bytes | memoryview) -> bytes: ...

    def verify(self, data: bytes | memoryview, tag: bytes | memoryview) -> bool: ...


class FrameStatus(enum.IntFlag):
    """Status bits of a :class:`Frame`."""

    DRIVE_ENABLED = 1 << 0
    WATCHDOG_TRIPPED = 1 << 1
    OBSERVE_MODE = 1 << 2
    EMULATOR = 1 << 3
    FAULT_INJECTED = 1 << 4
    COMMAND_APPLIED = 1 << 5


class CommandBits(enum.IntFlag):
    """Command bits of a :class:`Command`."""

    ENABLE = 1 << 0
    STOP = 1 << 1
    CLEAR_TRIP = 1 << 2


@dataclass(frozen=True)
class Frame:
    """What the rig's cards saw in one tick, and what its drive did (rig -> host).

    Attributes
    ----------
    sequence : int
        The rig's datagram counter (u32, wraps).
    clock_ns : int
        The rig's monotonic clock when the sample was taken (ns, arbitrary epoch).
    encoder_count : int
        The 24-bit wrapping encoder counter (2^14 sectors per revolution).
    adc_c1, adc_c3 : int
        12-bit bipolar ADC codes of the curvatures C1 and C3.
    dac_code : int
        12-bit bipolar DAC code the drive applied this tick.
    command_sequence : int
        ``sequence`` of the host command ``dac_code`` came from (valid with ``COMMAND_APPLIED``).
    reference_sectors : int
        The rig's own reference (encoder sectors) in observe mode, 0 otherwise.
    status : FrameStatus
    compat_flags : int
        Compatibility flags of the header (none defined; receivers ignore them).
    """

    sequence: int
    clock_ns: int
    encoder_count: int
    adc_c1: int
    adc_c3: int
    dac_code: int
    command_sequence: int
    reference_sectors: int
    status: FrameStatus
    compat_flags: int = 0


@dataclass(frozen=True)
class Command:
    """The host's torque code and drive requests for one tick (host -> rig).

    Attributes
    ----------
    sequence : int
        The host's datagram counter (u32, wraps).
    clock_ns : int
        The host's monotonic clock when the command was made (ns, arbitrary epoch).
    frame_sequence : int
        ``sequence`` of the frame this command answers.
    dac_code : int
        12-bit bipolar DAC code (+-10 V <-> +-11 N m).
    command_bits : CommandBits
    compat_flags : int
        Compatibility flags of the header.
    """

    sequence: int
    clock_ns: int
    frame_sequence: int
    dac_code: int
    command_bits: CommandBits
    compat_flags: int = 0


@dataclass(frozen=True)
class Reject:
    """Why a datagram was refused: ``reason`` from :data:`REJECT_REASONS`, ``detail`` for people."""

    reason: str
    detail: str

    def __post_init__(self) -> None:
        if self.reason not in REJECT_REASONS:
            raise ValueError(f"reason must be one of {REJECT_REASONS}, got {self.reason!r}")


# --- layouts -------------------------------------------------------------------------------------

_HEADER_FIELDS = (("magic", "2s"), ("version", "B"), ("type", "B"), ("incompat_flags", "B"),
                  ("compat_flags", "B"), ("sequence", "I"), ("clock_ns", "Q"))
_PREAMBLE = struct.Struct("<2sBBBB")
_CRC = struct.Struct("<I")
_U32 = (0, 2**32 - 1)
_ADC_CODE = (-(2 ** (ADC_BITS - 1)), 2 ** (ADC_BITS - 1) - 1)
_DAC_CODE = (-(2 ** (DAC_BITS - 1)), 2 ** (DAC_BITS - 1) - 1)
_COMMON_BOUNDS = {"sequence": _U32, "clock_ns": (0, 2**64 - 1), "compat_flags": (0, 255)}


@dataclass(frozen=True)
class _Layout:
    """One message type: its struct (header + payload), CRC seed, bounds and consistency rules."""

    name: str
    msg_type: int
    payload: tuple[tuple[str, str], ...]
    cls: type
    flags: tuple[str, type[enum.IntFlag]]
    bounds: dict[str, tuple[int, int]]
    rules: Callable[[Frame | Command], tuple[str, str] | None]

    @cached_property
    def text(self) -> bytes:
        """The layout text whose CRC-32 seeds the datagram's CRC (docs/protocol.md, 1.5)."""
        fields = " ".join(f"{n}:{c}" for n, c in _HEADER_FIELDS + self.payload)
        return f"fourbar-rig/{VERSION} {self.name} {fields}".encode("ascii")

    @cached_property
    def struct(self) -> struct.Struct:
        """Header + payload, little-endian, no padding."""
        return struct.Struct("<" + "".join(c for _, c in _HEADER_FIELDS + self.payload))

    @cached_property
    def seed(self) -> int:
        """CRC-32 of :attr:`text`: the start value of the datagram's CRC."""
        return zlib.crc32(self.text)

    @cached_property
    def all_bounds(self) -> tuple[tuple[str, tuple[int, int]], ...]:
        """(field, (low, high)) of the header's and the payload's bounded fields."""
        return tuple((_COMMON_BOUNDS | self.bounds).items())

    def problem(self, msg: Frame | Command) -> tuple[str, str] | None:
        """(field, "expected ..., got ...") of the first field out of range, or None."""
        for field, (low, high) in self.all_bounds:
            value = getattr(msg, field)
            if not isinstance(value, int) or not low <= value <= high:
                return field, f"expected an integer in [{low}, {high}], got {value!r}"
        return self.rules(msg)


def _frame_rules(f: Frame) -> tuple[str, str] | None:
    s = FrameStatus(f.status)
    enabled = FrameStatus.DRIVE_ENABLED in s
    observe = FrameStatus.OBSERVE_MODE in s
    if s & ~_FRAME_STATUS_BITS:
        return "status", f"expected reserved bits 0, got {int(s) & ~_FRAME_STATUS_BITS:#06x}"
    if FrameStatus.WATCHDOG_TRIPPED in s and enabled:
        return "status", "expected DRIVE_ENABLED clear while WATCHDOG_TRIPPED"
    if not enabled and f.dac_code != 0:
        return "dac_code", f"expected 0 while the drive is disabled, got {f.dac_code}"
    if FrameStatus.COMMAND_APPLIED in s and (not enabled or observe):
        return "status", "expected COMMAND_APPLIED only with DRIVE_ENABLED outside OBSERVE_MODE"
    if FrameStatus.FAULT_INJECTED in s and FrameStatus.EMULATOR not in s:
        return "status", "expected FAULT_INJECTED only with EMULATOR"
    if not observe and f.reference_sectors != 0:
        return "reference_sectors", f"expected 0 outside observe mode, got {f.reference_sectors}"
    return None


def _command_rules(c: Command) -> tuple[str, str] | None:
    b = CommandBits(c.command_bits)
    reserved = int(b) & ~_COMMAND_BITS
    if reserved:
        return "command_bits", f"expected reserved bits 0, got {reserved:#06x}"
    if CommandBits.ENABLE in b and CommandBits.STOP in b:
        return "command_bits", "expected ENABLE or STOP, got both"
    return None


_FRAME_STATUS_BITS = sum(int(m) for m in FrameStatus)
_COMMAND_BITS = sum(int(m) for m in CommandBits)
_FRAME = _Layout(
    "frame", FRAME_TYPE,
    (("encoder_count", "I"), ("adc_c1", "h"), ("adc_c3", "h"), ("dac_code", "h"),
     ("command_sequence", "I"), ("reference_sectors", "i"), ("status", "H")),
    Frame, ("status", FrameStatus),
    {"encoder_count": (0, 2**COUNTER_BITS - 1), "adc_c1": _ADC_CODE, "adc_c3": _ADC_CODE,
     "dac_code": _DAC_CODE, "command_sequence": _U32,
     "reference_sectors": (-(2**31), 2**31 - 1), "status": (0, 2**16 - 1)},
    _frame_rules)
_COMMAND = _Layout(
    "command", COMMAND_TYPE,
    (("frame_sequence", "I"), ("dac_code", "h"), ("command_bits", "H")),
    Command, ("command_bits", CommandBits),
    {"frame_sequence": _U32, "dac_code": _DAC_CODE, "command_bits": (0, 2**16 - 1)},
    _command_rules)
_LAYOUTS = {FRAME_TYPE: _FRAME, COMMAND_TYPE: _COMMAND}


def datagram_bytes(msg_type: int, authenticated: bool) -> int:
    """Length (bytes) of a datagram of ``msg_type`` (:data:`FRAME_TYPE` or :data:`COMMAND_TYPE`)."""
    return _LAYOUTS[msg_type].struct.size + (MAC_BYTES if authenticated else 0) + CRC_BYTES


def _encode(layout: _Layout, msg: Frame | Command, key: MessageKey | None) -> bytes:
    problem = layout.problem(msg)
    if problem is not None:
        raise MessageRangeError(f"{layout.name}.{problem[0]}: {problem[1]}")
    flags = AUTHENTICATED if key is not None else 0
    body = layout.struct.pack(
        MAGIC, VERSION, layout.msg_type, flags, msg.compat_flags, msg.sequence, msg.clock_ns,
        *(getattr(msg, name) for name, _ in layout.payload))
    if key is not None:
        body += key.mac(body)
    return body + _CRC.pack(zlib.crc32(body, layout.seed))


def _decode(layout: _Layout, data: bytes | bytearray | memoryview, key: MessageKey | None
            ) -> Frame | Command | Reject:
    n = len(data)
    if not HEADER_BYTES <= n <= MAX_DATAGRAM_BYTES:
        return Reject("size", f"expected {HEADER_BYTES} to {MAX_DATAGRAM_BYTES} bytes, got {n}")
    magic, version, msg_type, incompat, _ = _PREAMBLE.unpack_from(data)
    if magic != MAGIC:
        return Reject("magic", f"expected {MAGIC!r}, got {magic!r}")
    if version != VERSION:
        return Reject("version", f"expected version {VERSION}, got {version}")
    if msg_type != layout.msg_type:
        return Reject("type", f"expected a {layout.name} (type {layout.msg_type}), "
                      f"got type {msg_type}")
    if incompat & ~AUTHENTICATED:
        return Reject("flags", f"unknown incompatibility flags {incompat & ~AUTHENTICATED:#04x}")
    signed = bool(incompat & AUTHENTICATED)
    body_bytes = layout.struct.size
    expected = body_bytes + (MAC_BYTES if signed else 0) + CRC_BYTES
    if n != expected:
        kind = "an authenticated" if signed else "a plain"
        return Reject("size", f"expected {expected} bytes for {kind} {layout.name}, got {n}")
    (crc,) = _CRC.unpack_from(data, n - CRC_BYTES)
    if zlib.crc32(data[:n - CRC_BYTES], layout.seed) != crc:
        return Reject("crc", "checksum mismatch: corrupted, or another layout at the other end")
    if key is not None and not signed:
        return Reject("unauthenticated", "expected an authenticated datagram: this end has a key")
    if signed and key is None:
        return Reject("auth", "authenticated datagram, but this end has no key to check it")
    if signed and not key.verify(data[:body_bytes], data[body_bytes:n - CRC_BYTES]):
        return Reject("auth", "MAC mismatch: another key at the other end, or forged")
    values = layout.struct.unpack_from(data)
    payload = dict(zip((name for name, _ in layout.payload), values[7:]))
    flag_field, flag_type = layout.flags
    payload[flag_field] = flag_type(payload[flag_field])
    msg = layout.cls(sequence=values[5], clock_ns=values[6], compat_flags=values[4], **payload)
    problem = layout.problem(msg)
    if problem is not None:
        return Reject("range", f"{layout.name}.{problem[0]}: {problem[1]}")
    return msg


def encode_frame(frame: Frame, key: MessageKey | None = None) -> bytes:
    """The datagram of ``frame``, authenticated when a key is given (42 or 74 bytes).

    Raises
    ------
    MessageRangeError
        Naming the field out of range.
    """
    return _encode(_FRAME, frame, key)


def decode_frame(data: bytes | bytearray | memoryview, key: MessageKey | None = None
                 ) -> Frame | Reject:
    """The frame in ``data``, or why not; never raises on bad bytes.

    With a key, only frames authenticated with that key are accepted.
    """
    return _decode(_FRAME, data, key)


def encode_command(command: Command, key: MessageKey | None = None) -> bytes:
    """The datagram of ``command`` (30 or 62 bytes).  Raises :class:`MessageRangeError`."""
    return _encode(_COMMAND, command, key)


def decode_command(data: bytes | bytearray | memoryview, key: MessageKey | None = None
                   ) -> Command | Reject:
    """The command in ``data``, or why not; never raises on bad bytes."""
    return _decode(_COMMAND, data, key)


def check_signal_config(cfg: SignalConfig) -> None:
    """Refuse a signal chain whose widths this protocol version cannot carry (24/12/12 bits).

    Raises
    ------
    SpecError
        Naming ``signals.counter_bits``, ``signals.adc_bits`` or ``signals.dac_bits``.
    """
    for field, bits in (("counter_bits", COUNTER_BITS), ("adc_bits", ADC_BITS),
                        ("dac_bits", DAC_BITS)):
        if getattr(cfg, field) != bits:
            raise SpecError(f"signals.{field}", f"expected {bits} (rig protocol version "
                            f"{VERSION}), got {getattr(cfg, field)}", cfg.source)
