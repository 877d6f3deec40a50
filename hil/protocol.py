"""The rig wire protocol, version 2: the datagrams, their layouts, encoders and checked decoders.

The specification is ``docs/protocol.md`` (byte by byte); this module implements its sections 1-4
and nothing else.  Pure: no sockets, no threads, no clocks (callers put their clocks into the
messages).

- The session's messages, :class:`Frame` (rig -> host, one per tick) and :class:`Command` (host
  -> rig), and the handshake's, :class:`Hello`, :class:`Challenge`, :class:`Answer` and
  :class:`Refuse` (section 5), all behind one 22-byte header.
- :func:`encode` makes any of them; :func:`decode` reads the types an end reads
  (:data:`HOST_READS`, :data:`RIG_READS`) and asks the caller for the key of each datagram from
  its type and session (the session's state lives in :mod:`hil.session`).  Decoders never raise
  on bad bytes: they return a :class:`Reject` with a reason from :data:`REJECT_REASONS`.
  Encoders raise :class:`MessageRangeError` on a field out of range.
- Authentication takes any :class:`MessageKey` (the handshake's and the sessions' keys of
  :mod:`hil.session_keys`).  Replay protection is :mod:`hil.replay`, endpoints and key files
  :mod:`hil.endpoints`.
"""

from __future__ import annotations

import enum
import struct
import zlib
from collections.abc import Callable, Collection
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Protocol, Union

from model_builder.errors import SpecError, TwinError

if TYPE_CHECKING:
    from hil.signals import SignalConfig

MAGIC = b"FB"
VERSION = 2
FRAME_TYPE = 1
COMMAND_TYPE = 2
HELLO_TYPE = 3
CHALLENGE_TYPE = 4
ANSWER_TYPE = 5
REFUSE_TYPE = 6
HOST_READS = frozenset({FRAME_TYPE, CHALLENGE_TYPE, REFUSE_TYPE})
"""The message types a host reads (the rig's): a decoder refuses any other as ``type``."""
RIG_READS = frozenset({COMMAND_TYPE, HELLO_TYPE, ANSWER_TYPE})
"""The message types a rig reads (the host's)."""
AUTHENTICATED = 0x01
"""Incompatibility flag bit 0: a 32-byte HMAC-SHA256 follows the payload."""
HEADER_BYTES = 22
NONCE_BYTES = 16
MAC_BYTES = 32
CRC_BYTES = 4
MAX_DATAGRAM_BYTES = 128
COUNTER_BITS = 24
ADC_BITS = 12
DAC_BITS = 12

REJECT_REASONS = ("size", "magic", "version", "type", "flags", "crc", "source", "session",
                  "unauthenticated", "auth", "range", "duplicate", "stale", "out_of_order",
                  "clock-jump", "busy")
"""Every reason a datagram is refused for; the meaning of each is in docs/protocol.md, section 4."""


class ProtocolError(TwinError):
    """Root of the protocol's errors."""


class MessageRangeError(ProtocolError, ValueError):
    """A message to encode has a field outside its range (docs/protocol.md, sections 1.2-1.7); an
    input error, so also a ``ValueError``."""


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


class RefuseReason(enum.IntEnum):
    """Why a rig refused a hello (:class:`Refuse`)."""

    BUSY = 1
    """Another host's session is live: the rig heard its peer within its peer timeout."""


@dataclass(frozen=True)
class Frame:
    """What the rig's cards saw in one tick, and what its drive did (rig -> host).

    Attributes
    ----------
    sequence : int
        The rig's tick counter (u32, wraps).
    clock_ns : int
        The rig's monotonic clock when the sample was taken (ns, arbitrary epoch).
    encoder_count : int
        The 24-bit wrapping encoder counter (2^14 sectors per revolution).
    adc_c1, adc_c3 : int
        12-bit bipolar ADC codes of the curvatures C1 and C3.
    dac_code : int
        12-bit bipolar DAC code the drive applied this tick.
    command_sequence : int
        ``sequence`` of the host command ``dac_code`` came from with ``COMMAND_APPLIED``, else 0.
    reference_sectors : int
        The rig's own reference (encoder sectors) in observe mode, 0 otherwise.
    status : FrameStatus
    compat_flags : int
        Compatibility flags of the header (none defined; receivers ignore them).
    session : int
        The session's id (u32, from its challenge).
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
    session: int = 0


@dataclass(frozen=True)
class Command:
    """The host's torque code and drive requests for one tick (host -> rig).

    Attributes
    ----------
    sequence : int
        The host's datagram counter in the session (u32, wraps).
    clock_ns : int
        The host's monotonic clock when the command was made (ns, arbitrary epoch).
    frame_sequence : int
        ``sequence`` of the frame this command answers.
    dac_code : int
        12-bit bipolar DAC code (+-10 V <-> +-11 N m).
    command_bits : CommandBits
    compat_flags : int
        Compatibility flags of the header.
    session : int
        The session's id.
    """

    sequence: int
    clock_ns: int
    frame_sequence: int
    dac_code: int
    command_bits: CommandBits
    compat_flags: int = 0
    session: int = 0


@dataclass(frozen=True)
class Hello:
    """A host asks to open a session (host -> rig; session 0).

    ``host_nonce``: the host's 16 fresh random bytes for this opening; ``sequence`` counts the
    host's hellos, ``clock_ns`` its clock (both informational).
    """

    sequence: int
    clock_ns: int
    host_nonce: bytes
    compat_flags: int = 0
    session: int = 0


@dataclass(frozen=True)
class Challenge:
    """The rig's answer to a hello (rig -> host): the new session's id in ``session``, the
    hello's nonce echoed, the rig's 16 fresh random bytes."""

    sequence: int
    clock_ns: int
    host_nonce: bytes
    rig_nonce: bytes
    compat_flags: int = 0
    session: int = 0


@dataclass(frozen=True)
class Answer:
    """The host's answer to a challenge (host -> rig): the first datagram of its session
    stream, both nonces echoed, authenticated with the session's host -> rig key."""

    sequence: int
    clock_ns: int
    host_nonce: bytes
    rig_nonce: bytes
    compat_flags: int = 0
    session: int = 0


@dataclass(frozen=True)
class Refuse:
    """The rig will not open a session now (rig -> host; session 0): the hello's nonce echoed,
    the :class:`RefuseReason`."""

    sequence: int
    clock_ns: int
    host_nonce: bytes
    reason: RefuseReason
    compat_flags: int = 0
    session: int = 0


Message = Union[Frame, Command, Hello, Challenge, Answer, Refuse]


@dataclass(frozen=True)
class Reject:
    """Why a datagram was refused: ``reason`` from :data:`REJECT_REASONS`, ``detail`` for people."""

    reason: str
    detail: str

    def __post_init__(self) -> None:
        if self.reason not in REJECT_REASONS:
            raise ValueError(f"reason must be one of {REJECT_REASONS}, got {self.reason!r}")


KeyFor = Callable[[int, int], Union["MessageKey", None, Reject]]
"""``key_for(msg_type, session)``: the key a datagram of that type and session must carry a MAC
of, None when the receiving end has no key, or a :class:`Reject` (``source``, ``session``)."""


# --- layouts -------------------------------------------------------------------------------------

_HEADER_FIELDS = (("magic", "2s"), ("version", "B"), ("type", "B"), ("incompat_flags", "B"),
                  ("compat_flags", "B"), ("session", "I"), ("sequence", "I"), ("clock_ns", "Q"))
_N_HEADER = len(_HEADER_FIELDS)
_PREAMBLE = struct.Struct("<2sBBBBI")
_CRC = struct.Struct("<I")
_U32 = (0, 2**32 - 1)
_ADC_CODE = (-(2 ** (ADC_BITS - 1)), 2 ** (ADC_BITS - 1) - 1)
_DAC_CODE = (-(2 ** (DAC_BITS - 1)), 2 ** (DAC_BITS - 1) - 1)
_COMMON_BOUNDS = {"session": _U32, "sequence": _U32, "clock_ns": (0, 2**64 - 1),
                  "compat_flags": (0, 255)}
_NONCE = f"{NONCE_BYTES}s"


@dataclass(frozen=True)
class _Layout:
    """One message type: its struct (header + payload), CRC seed, bounds and consistency rules."""

    name: str
    msg_type: int
    payload: tuple[tuple[str, str], ...]
    cls: type
    enums: dict[str, type]
    bounds: dict[str, tuple[int, int]]
    rules: Callable[[Message], tuple[str, str] | None]

    @cached_property
    def text(self) -> bytes:
        """The layout text whose CRC-32 seeds the datagram's CRC (docs/protocol.md, 1.9)."""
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

    def problem(self, msg: Message) -> tuple[str, str] | None:
        """(field, "expected ..., got ...") of the first field out of range, or None."""
        if type(msg) is not self.cls:
            return "type", f"expected a {self.cls.__name__}, got {type(msg).__name__}"
        for field, (low, high) in self.all_bounds:
            value = getattr(msg, field)
            if not isinstance(value, int) or not low <= value <= high:
                return field, f"expected an integer in [{low}, {high}], got {value!r}"
        for field, code in self.payload:
            value = getattr(msg, field)
            if code == _NONCE and not (isinstance(value, bytes) and len(value) == NONCE_BYTES):
                return field, f"expected {NONCE_BYTES} bytes, got {value!r}"
        return self.rules(msg)


def _frame_rules(f: Frame) -> tuple[str, str] | None:
    s = FrameStatus(f.status)
    enabled = FrameStatus.DRIVE_ENABLED in s
    observe = FrameStatus.OBSERVE_MODE in s
    applied = FrameStatus.COMMAND_APPLIED in s
    if s & ~_FRAME_STATUS_BITS:
        return "status", f"expected reserved bits 0, got {int(s) & ~_FRAME_STATUS_BITS:#06x}"
    if FrameStatus.WATCHDOG_TRIPPED in s and enabled:
        return "status", "expected DRIVE_ENABLED clear while WATCHDOG_TRIPPED"
    if not enabled and f.dac_code != 0:
        return "dac_code", f"expected 0 while the drive is disabled, got {f.dac_code}"
    if applied and (not enabled or observe):
        return "status", "expected COMMAND_APPLIED only with DRIVE_ENABLED outside OBSERVE_MODE"
    if not applied and f.command_sequence != 0:
        return "command_sequence", f"expected 0 without COMMAND_APPLIED, got {f.command_sequence}"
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


def _refuse_rules(r: Refuse) -> tuple[str, str] | None:
    if r.reason not in _REFUSE_REASONS:
        return "reason", f"expected one of {sorted(_REFUSE_REASONS)}, got {r.reason}"
    return None


def _no_rules(msg: Message) -> None:
    return None


_FRAME_STATUS_BITS = sum(int(m) for m in FrameStatus)
_COMMAND_BITS = sum(int(m) for m in CommandBits)
_REFUSE_REASONS = frozenset(int(r) for r in RefuseReason)
_NONCES = (("host_nonce", _NONCE), ("rig_nonce", _NONCE))
_LAYOUTS = {layout.msg_type: layout for layout in (
    _Layout("frame", FRAME_TYPE,
            (("encoder_count", "I"), ("adc_c1", "h"), ("adc_c3", "h"), ("dac_code", "h"),
             ("command_sequence", "I"), ("reference_sectors", "i"), ("status", "H")),
            Frame, {"status": FrameStatus},
            {"encoder_count": (0, 2**COUNTER_BITS - 1), "adc_c1": _ADC_CODE, "adc_c3": _ADC_CODE,
             "dac_code": _DAC_CODE, "command_sequence": _U32,
             "reference_sectors": (-(2**31), 2**31 - 1), "status": (0, 2**16 - 1)},
            _frame_rules),
    _Layout("command", COMMAND_TYPE,
            (("frame_sequence", "I"), ("dac_code", "h"), ("command_bits", "H")),
            Command, {"command_bits": CommandBits},
            {"frame_sequence": _U32, "dac_code": _DAC_CODE, "command_bits": (0, 2**16 - 1)},
            _command_rules),
    _Layout("hello", HELLO_TYPE, (("host_nonce", _NONCE),), Hello, {}, {}, _no_rules),
    _Layout("challenge", CHALLENGE_TYPE, _NONCES, Challenge, {}, {}, _no_rules),
    _Layout("answer", ANSWER_TYPE, _NONCES, Answer, {}, {}, _no_rules),
    _Layout("refuse", REFUSE_TYPE, (("host_nonce", _NONCE), ("reason", "H")), Refuse,
            {"reason": RefuseReason}, {"reason": (0, 2**16 - 1)}, _refuse_rules),
)}
_BY_CLASS = {layout.cls: layout for layout in _LAYOUTS.values()}


def layout_text(msg_type: int) -> bytes:
    """The layout text of ``msg_type`` (its CRC-32 seeds the datagram's CRC; section 1.9)."""
    return _LAYOUTS[msg_type].text


def datagram_bytes(msg_type: int, authenticated: bool) -> int:
    """Length (bytes) of a datagram of ``msg_type``, with or without its MAC."""
    return _LAYOUTS[msg_type].struct.size + (MAC_BYTES if authenticated else 0) + CRC_BYTES


def encode(msg: Message, key: MessageKey | None = None) -> bytes:
    """The datagram of ``msg``, authenticated when a key is given (section 1).

    Raises
    ------
    MessageRangeError
        Naming the message and the field out of range.
    """
    layout = _BY_CLASS.get(type(msg))
    if layout is None:
        raise MessageRangeError(f"expected a protocol message, got {type(msg).__name__}")
    problem = layout.problem(msg)
    if problem is not None:
        raise MessageRangeError(f"{layout.name}.{problem[0]}: {problem[1]}")
    flags = AUTHENTICATED if key is not None else 0
    body = layout.struct.pack(
        MAGIC, VERSION, layout.msg_type, flags, msg.compat_flags, msg.session, msg.sequence,
        msg.clock_ns, *(getattr(msg, name) for name, _ in layout.payload))
    if key is not None:
        body += key.mac(body)
    return body + _CRC.pack(zlib.crc32(body, layout.seed))


def decode(data: bytes | bytearray | memoryview, reads: Collection[int], key_for: KeyFor
           ) -> Message | Reject:
    """The message in ``data``, or why not (docs/protocol.md, section 4); never raises on bad
    bytes.

    Parameters
    ----------
    data : bytes-like
        One datagram.
    reads : collection of int
        The message types this end reads (:data:`HOST_READS` or :data:`RIG_READS`).
    key_for : callable
        ``key_for(msg_type, session)`` once the datagram is intact (its CRC checked): the key
        its MAC must verify with, None when this end has no key, or a :class:`Reject`
        (``source``, ``session``) that is returned as it is.
    """
    n = len(data)
    if not HEADER_BYTES <= n <= MAX_DATAGRAM_BYTES:
        return Reject("size", f"expected {HEADER_BYTES} to {MAX_DATAGRAM_BYTES} bytes, got {n}")
    magic, version, msg_type, incompat, _, session = _PREAMBLE.unpack_from(data)
    if magic != MAGIC:
        return Reject("magic", f"expected {MAGIC!r}, got {magic!r}")
    if version != VERSION:
        return Reject("version", f"protocol v{version}, this host speaks v{VERSION}")
    layout = _LAYOUTS.get(msg_type)
    if layout is None or msg_type not in reads:
        names = ", ".join(f"{_LAYOUTS[t].name} ({t})" for t in sorted(reads))
        return Reject("type", f"expected {names}, got type {msg_type}")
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
    key = key_for(msg_type, session)
    if isinstance(key, Reject):
        return key
    if key is not None and not signed:
        return Reject("unauthenticated", "expected an authenticated datagram: this end has a key")
    if signed and key is None:
        return Reject("auth", "authenticated datagram, but this end has no key to check it")
    if signed and not key.verify(data[:body_bytes], data[body_bytes:n - CRC_BYTES]):
        return Reject("auth", f"MAC mismatch: another key at the other end, forged, or of "
                      f"another session ({layout.name} of session {session:#010x})")
    values = layout.struct.unpack_from(data)
    payload = dict(zip((name for name, _ in layout.payload), values[_N_HEADER:]))
    for field, kind in layout.enums.items():
        try:
            payload[field] = kind(payload[field])
        except ValueError:
            return Reject("range", f"{layout.name}.{field}: expected one of "
                          f"{[int(m) for m in kind]}, got {payload[field]}")
    msg = layout.cls(sequence=values[6], clock_ns=values[7], compat_flags=values[4],
                     session=session, **payload)
    problem = layout.problem(msg)
    if problem is not None:
        return Reject("range", f"{layout.name}.{problem[0]}: {problem[1]}")
    return msg


def _any_session(key: MessageKey | None) -> KeyFor:
    return lambda msg_type, session: key


def encode_frame(frame: Frame, key: MessageKey | None = None) -> bytes:
    """The datagram of ``frame`` (46 bytes, 78 authenticated).  Raises
    :class:`MessageRangeError`."""
    return encode(frame, key)


def decode_frame(data: bytes | bytearray | memoryview, key: MessageKey | None = None
                 ) -> Frame | Reject:
    """The frame in ``data`` checked with ``key``, of any session, or why not.

    For tools and tests that read frames with a known key; a host's link decodes with
    :func:`decode` and its session's rules.
    """
    return decode(data, (FRAME_TYPE,), _any_session(key))


def encode_command(command: Command, key: MessageKey | None = None) -> bytes:
    """The datagram of ``command`` (34 bytes, 66 authenticated).  Raises
    :class:`MessageRangeError`."""
    return encode(command, key)


def decode_command(data: bytes | bytearray | memoryview, key: MessageKey | None = None
                   ) -> Command | Reject:
    """The command in ``data`` checked with ``key``, of any session, or why not (see
    :func:`decode_frame`)."""
    return decode(data, (COMMAND_TYPE,), _any_session(key))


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
