"""The rig wire protocol (hil.protocol, hil.session_keys, hil.replay, hil.endpoints) against
docs/protocol.md.

The datagrams of the golden tests and of the reject table are built here by hand with the struct
formats, layout texts, constants and key derivation written in the document (HKDF written out
below from RFC 5869), not with the module's own tables.
"""

import hashlib
import hmac
import ipaddress
import os
import random
import re
import socket
import struct
import subprocess
import sys
import zlib
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest

from hil.endpoints import (AuthKey, Endpoint, ProtocolConfigError, check_endpoint, check_source,
                           load_key, parse_rig_url)
from hil.protocol import (ANSWER_TYPE, CHALLENGE_TYPE, COMMAND_TYPE, FRAME_TYPE, HELLO_TYPE,
                          HOST_READS, MAX_DATAGRAM_BYTES, REFUSE_TYPE, REJECT_REASONS, RIG_READS,
                          Answer, Challenge, Command, CommandBits, Frame, FrameStatus, Hello,
                          MessageRangeError, Refuse, RefuseReason, Reject, check_signal_config,
                          datagram_bytes, decode, decode_command, decode_frame, encode,
                          encode_command, encode_frame)
from hil.replay import Accepted, ReplayGuard
from hil.session_keys import handshake_key, hkdf_sha256, session_keys
from hil.signals import load_signal_config
from model_builder.errors import SpecError, TwinError
from model_builder.spec import DEFAULT_SPEC_PATH

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text(encoding="utf-8")

# --- the spec, transcribed from docs/protocol.md ----------------------------------------------
HEADER = "<2sBBBBIIQ"
HEADER_TEXT = ("magic:2s version:B type:B incompat_flags:B compat_flags:B session:I sequence:I "
               "clock_ns:Q")
PAYLOADS = {
    FRAME_TYPE: ("frame", "IhhhIiH", "encoder_count:I adc_c1:h adc_c3:h dac_code:h "
                 "command_sequence:I reference_sectors:i status:H"),
    COMMAND_TYPE: ("command", "IhH", "frame_sequence:I dac_code:h command_bits:H"),
    HELLO_TYPE: ("hello", "16s", "host_nonce:16s"),
    CHALLENGE_TYPE: ("challenge", "16s16s", "host_nonce:16s rig_nonce:16s"),
    ANSWER_TYPE: ("answer", "16s16s", "host_nonce:16s rig_nonce:16s"),
    REFUSE_TYPE: ("refuse", "16sH", "host_nonce:16s reason:H"),
}
SPEC = {t: (HEADER + fmt, f"fourbar-rig/2 {name} {HEADER_TEXT} {fields}".encode())
        for t, (name, fmt, fields) in PAYLOADS.items()}
FRAME_FORMAT, FRAME_TEXT = SPEC[FRAME_TYPE]
COMMAND_FORMAT, COMMAND_TEXT = SPEC[COMMAND_TYPE]
EXAMPLE_KEY = bytes(range(32))
HOST_NONCE, RIG_NONCE, SESSION = bytes(range(0xA0, 0xB0)), bytes(range(0xB0, 0xC0)), 0x1A2B3C4D
KEY = AuthKey(EXAMPLE_KEY)
OTHER_KEY = AuthKey(bytes(range(1, 33)))


def hkdf(salt, ikm, info, length):
    """RFC 5869 HKDF-SHA256, written out: extract, then expand T(1) T(2) ..."""
    prk = hmac.new(salt or bytes(32), ikm, hashlib.sha256).digest()
    okm, block, i = b"", b"", 1
    while len(okm) < length:
        block = hmac.new(prk, block + info + bytes([i]), hashlib.sha256).digest()
        okm, i = okm + block, i + 1
    return okm[:length]


K_HS = hkdf(b"", EXAMPLE_KEY, b"fourbar-rig/2 handshake", 32)
_SESSION_OKM = hkdf(HOST_NONCE + RIG_NONCE, EXAMPLE_KEY, b"fourbar-rig/2 session", 64)
K_HR, K_RH = _SESSION_OKM[:32], _SESSION_OKM[32:]
KEYS = session_keys(KEY, HOST_NONCE, RIG_NONCE)
HS = handshake_key(KEY)

S = FrameStatus
# Addresses other than 127.x.x.x are constructed from integers and never sent to.
NON_LOOPBACK_V4 = ipaddress.IPv4Address(10 << 24 | 5)
NON_LOOPBACK_V6 = ipaddress.IPv6Address(0x2001_0DB8 << 96 | 1)
LOOPBACK_V6 = ipaddress.IPv6Address(1)
MAPPED_LOOPBACK = ipaddress.IPv6Address(0xFFFF_7F00_0001)  # IPv4-mapped 127.0.0.1
GOOD_FRAME = Frame(1000, 2_000_000_000, 2**24 - 2, -1234, 517, -300, 999, 0,
                   S.DRIVE_ENABLED | S.EMULATOR | S.COMMAND_APPLIED, session=SESSION)
GOOD_COMMAND = Command(7, 1_500_000, 1000, 1000, CommandBits.ENABLE | CommandBits.CLEAR_TRIP,
                       session=SESSION)
HELLO = Hello(0, 1_000_000, HOST_NONCE)
CHALLENGE = Challenge(0, 5_000_000_000, HOST_NONCE, RIG_NONCE, session=SESSION)
ANSWER = Answer(0, 1_250_000, HOST_NONCE, RIG_NONCE, session=SESSION)
REFUSE = Refuse(3, 5_000_000_000, HOST_NONCE, RefuseReason.BUSY)


def by_hand(msg_type, payload, *, session=SESSION, sequence=1, clock_ns=10, incompat=0, compat=0,
            key=None, magic=b"FB", version=2, crc_fix=0):
    """A datagram assembled from the document: header, payload, [HMAC-SHA256], seeded CRC-32."""
    fmt, text = SPEC[msg_type]
    body = struct.pack(fmt, magic, version, msg_type, incompat, compat, session, sequence,
                       clock_ns, *payload)
    if key is not None:
        body += hmac.new(key, body, hashlib.sha256).digest()
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(text)) ^ crc_fix)


def doc_hex(name):
    block = re.search(rf"```{name}\n(.*?)```", DOC, re.S)
    return bytes.fromhex(block.group(1))


def frame_payload(**changes):
    fields = dict(encoder_count=5, adc_c1=0, adc_c3=0, dac_code=0, command_sequence=0,
                  reference_sectors=0, status=0) | changes
    return tuple(fields.values())


def command_payload(**changes):
    return tuple((dict(frame_sequence=0, dac_code=0, command_bits=0) | changes).values())


def with_crc(data, msg_type):
    """``data`` with its CRC recomputed (to get past the CRC check on purpose)."""
    body = data[:-4]
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(SPEC[msg_type][1])))


# --- layout and golden datagrams -----------------------------------------------------------------

def test_layout_texts_and_sizes_are_those_of_the_document():
    sizes = {FRAME_TYPE: (42, 46, 78), COMMAND_TYPE: (30, 34, 66), HELLO_TYPE: (38, 42, 74),
             CHALLENGE_TYPE: (54, 58, 90), ANSWER_TYPE: (54, 58, 90), REFUSE_TYPE: (40, 44, 76)}
    for msg_type, (body, plain, signed) in sizes.items():
        fmt, text = SPEC[msg_type]
        assert text.decode() in DOC and f"`{fmt}` ({body} bytes) | {plain} | {signed} |" in DOC
        assert struct.calcsize(fmt) == body
        assert datagram_bytes(msg_type, False) == plain and datagram_bytes(msg_type, True) == signed
        assert signed <= MAX_DATAGRAM_BYTES == 128
    assert HOST_READS == {FRAME_TYPE, CHALLENGE_TYPE, REFUSE_TYPE}
    assert RIG_READS == {COMMAND_TYPE, HELLO_TYPE, ANSWER_TYPE}


def test_hkdf_is_rfc_5869():
    """RFC 5869, appendix A, test cases 1 and 3 (SHA-256)."""
    okm = hkdf_sha256(bytes(range(13)), b"\x0b" * 22, bytes(range(0xF0, 0xFA)), 42)
    assert okm.hex() == ("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007"
                         "208d5b887185865")
    assert hkdf_sha256(b"", b"\x0b" * 22, b"", 42).hex() == (
        "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8")


def test_the_example_keys_are_those_of_the_document():
    block = re.search(r"```golden-keys\n(.*?)```", DOC, re.S).group(1)
    doc = dict(line.split() for line in block.strip().splitlines())
    assert doc == {"K_hs": K_HS.hex(), "K_hr": K_HR.hex(), "K_rh": K_RH.hex()}
    data = b"any bytes"
    for derived, expected in ((HS, K_HS), (KEYS.host_to_rig, K_HR), (KEYS.rig_to_host, K_RH)):
        assert derived.mac(data) == hmac.new(expected, data, hashlib.sha256).digest()


GOLDEN = [  # (doc block, by hand, the message, its key)
    ("golden-hello", (HELLO_TYPE, (HOST_NONCE,), dict(session=0, sequence=0, clock_ns=1_000_000,
                                                     incompat=1, key=K_HS)), HELLO, HS),
    ("golden-hello-plain", (HELLO_TYPE, (HOST_NONCE,), dict(session=0, sequence=0,
                                                           clock_ns=1_000_000)), HELLO, None),
    ("golden-challenge", (CHALLENGE_TYPE, (HOST_NONCE, RIG_NONCE), dict(
        sequence=0, clock_ns=5_000_000_000, incompat=1, key=K_HS)), CHALLENGE, HS),
    ("golden-answer", (ANSWER_TYPE, (HOST_NONCE, RIG_NONCE), dict(
        sequence=0, clock_ns=1_250_000, incompat=1, key=K_HR)), ANSWER, KEYS.host_to_rig),
    ("golden-refuse", (REFUSE_TYPE, (HOST_NONCE, 1), dict(
        session=0, sequence=3, clock_ns=5_000_000_000, incompat=1, key=K_HS)), REFUSE, HS),
    ("golden-frame", (FRAME_TYPE, (2**24 - 2, -1234, 517, -300, 999, 0, 0x29), dict(
        sequence=1000, clock_ns=2_000_000_000)), GOOD_FRAME, None),
    ("golden-frame-authenticated", (FRAME_TYPE, (2**24 - 2, -1234, 517, -300, 999, 0, 0x29), dict(
        sequence=1000, clock_ns=2_000_000_000, incompat=1, key=K_RH)), GOOD_FRAME,
     KEYS.rig_to_host),
    ("golden-command", (COMMAND_TYPE, (1000, 1000, 0x0005), dict(
        sequence=7, clock_ns=1_500_000, incompat=1, key=K_HR)), GOOD_COMMAND, KEYS.host_to_rig),
]


@pytest.mark.parametrize("name, hand, msg, key", GOLDEN, ids=[g[0] for g in GOLDEN])
def test_golden_datagrams_match_the_document_byte_for_byte(name, hand, msg, key):
    msg_type, payload, options = hand
    data = by_hand(msg_type, payload, **options)
    assert data == doc_hex(name) == encode(msg, key)
    assert data[:3] == b"FB\x02" and data[3] == msg_type
    reads = HOST_READS if msg_type in HOST_READS else RIG_READS
    assert decode(data, reads, lambda t, s: key) == msg


def test_crc_seed_is_the_crc_of_the_layout_text_prefix():
    data = encode_frame(GOOD_FRAME)
    assert struct.unpack("<I", data[-4:])[0] == zlib.crc32(FRAME_TEXT + data[:-4])


def test_a_version_1_datagram_is_refused_by_name():
    """The golden frame of version 1 (docs/protocol.md of v1): its byte 2 is 1."""
    v1 = bytes.fromhex("46 42 01 01 00 00 e8 03 00 00 00 94 35 77 00 00 00 00 fe ff ff 00 2e fb"
                       " 05 02 d4 fe e7 03 00 00 00 00 00 00 29 00 cc b3 13 41")
    for reads in (HOST_READS, RIG_READS):
        result = decode(v1, reads, lambda t, s: None)
        assert result == Reject("version", "protocol v1, this host speaks v2")
    assert "`protocol v1, this host speaks v2`" in DOC


# --- round trips ---------------------------------------------------------------------------------

FRAMES = [
    GOOD_FRAME,
    Frame(0, 0, 0, -2048, 2047, 0, 0, 0, S(0), session=2**32 - 1),
    Frame(2**32 - 1, 2**64 - 1, 2**24 - 1, 2047, -2048, 2047, 0, -2**31,
          S.DRIVE_ENABLED | S.OBSERVE_MODE | S.EMULATOR | S.FAULT_INJECTED, compat_flags=255),
    Frame(9, 9, 9, 0, 0, 5, 2**32 - 1, 0, S.DRIVE_ENABLED | S.COMMAND_APPLIED),
    Frame(5, 6, 7, 8, 9, 0, 0, 2**31 - 1, S.OBSERVE_MODE),
    Frame(5, 6, 7, 8, 9, 0, 0, 0, S.WATCHDOG_TRIPPED | S.EMULATOR),
]
COMMANDS = [
    GOOD_COMMAND,
    Command(0, 0, 0, -2048, CommandBits(0)),
    Command(2**32 - 1, 2**64 - 1, 2**32 - 1, 2047, CommandBits.STOP | CommandBits.CLEAR_TRIP, 3),
]


HANDSHAKE = [HELLO, CHALLENGE, ANSWER, REFUSE, Hello(2**32 - 1, 2**64 - 1, bytes(16), 7),
             Challenge(1, 2, bytes(16), b"\xff" * 16, session=1)]


@pytest.mark.parametrize("key", [None, HS], ids=["plain", "authenticated"])
@pytest.mark.parametrize("frame", FRAMES)
def test_frame_round_trip(frame, key):
    decoded = decode_frame(encode_frame(frame, key), key)
    assert decoded == frame and isinstance(decoded.status, FrameStatus)
    assert decode_frame(bytearray(encode_frame(frame, key)), key) == frame
    assert decode_frame(memoryview(encode_frame(frame, key)), key) == frame


@pytest.mark.parametrize("key", [None, HS], ids=["plain", "authenticated"])
@pytest.mark.parametrize("command", COMMANDS)
def test_command_round_trip(command, key):
    decoded = decode_command(encode_command(command, key), key)
    assert decoded == command and isinstance(decoded.command_bits, CommandBits)


@pytest.mark.parametrize("key", [None, HS], ids=["plain", "authenticated"])
@pytest.mark.parametrize("msg", HANDSHAKE, ids=lambda m: type(m).__name__)
def test_handshake_round_trip(msg, key):
    reads = RIG_READS if isinstance(msg, (Hello, Answer)) else HOST_READS
    decoded = decode(encode(msg, key), reads, lambda t, s: key)
    assert decoded == msg
    if isinstance(msg, Refuse):
        assert isinstance(decoded.reason, RefuseReason)


def test_key_for_sees_type_and_session_and_its_reject_is_returned():
    seen = []

    def key_for(msg_type, session):
        seen.append((msg_type, session))
        return Reject("session", "not this one")

    assert decode(encode(GOOD_FRAME), HOST_READS, key_for) == Reject("session", "not this one")
    assert decode(encode(HELLO), RIG_READS, key_for).reason == "session"
    assert seen == [(FRAME_TYPE, SESSION), (HELLO_TYPE, 0)]
    bad = bytearray(encode(GOOD_FRAME))
    bad[30] ^= 1
    assert decode(bytes(bad), HOST_READS, key_for).reason == "crc" and len(seen) == 2


# --- corruption and every reject reason ----------------------------------------------------------

@pytest.mark.parametrize("key", [None, HS], ids=["plain", "authenticated"])
@pytest.mark.parametrize("msg", [GOOD_FRAME, GOOD_COMMAND, *HANDSHAKE[:4]],
                         ids=lambda m: type(m).__name__)
def test_corrupting_any_byte_is_rejected(msg, key):
    data = encode(msg, key)
    reasons = Counter()
    for i in range(len(data)):
        for mask in (1, 2, 4, 8, 16, 32, 64, 128, 255):
            bad = bytearray(data)
            bad[i] ^= mask
            result = decode(bytes(bad), HOST_READS | RIG_READS, lambda t, s: key)
            assert isinstance(result, Reject), (i, mask)
            reasons[result.reason] += 1
    assert reasons["crc"] >= 9 * (len(data) - 6)  # everything after the preamble: the CRC
    assert set(reasons) <= {"magic", "version", "type", "flags", "size", "crc"}


REJECTS = [
    ("size", b"", None),
    ("size", encode_frame(GOOD_FRAME)[:21], None),
    ("size", encode_frame(GOOD_FRAME)[:-1], None),
    ("size", encode_frame(GOOD_FRAME) + b"\0", None),
    ("size", encode_frame(GOOD_FRAME, HS) + bytes(MAX_DATAGRAM_BYTES), None),
    ("size", by_hand(FRAME_TYPE, frame_payload(), incompat=1), None),  # flag set, no MAC
    ("magic", by_hand(FRAME_TYPE, frame_payload(), magic=b"BF"), None),
    ("version", by_hand(FRAME_TYPE, frame_payload(), version=1), None),
    ("version", by_hand(FRAME_TYPE, frame_payload(), version=3), None),
    ("type", encode_command(GOOD_COMMAND), None),
    ("type", encode(HELLO), None),
    ("type", by_hand(FRAME_TYPE, frame_payload())[:3] + b"\x07" + bytes(42), None),
    ("flags", by_hand(FRAME_TYPE, frame_payload(), incompat=0x80), None),
    ("crc", by_hand(FRAME_TYPE, frame_payload(), crc_fix=1), None),
    ("crc", by_hand(FRAME_TYPE, frame_payload())[:42] + bytes(4), None),
    ("unauthenticated", encode_frame(GOOD_FRAME), KEYS.rig_to_host),
    ("auth", encode_frame(GOOD_FRAME, KEYS.rig_to_host), None),
    ("auth", encode_frame(GOOD_FRAME, session_keys(OTHER_KEY, HOST_NONCE, RIG_NONCE).rig_to_host),
     KEYS.rig_to_host),
    ("auth", encode_frame(GOOD_FRAME, KEYS.host_to_rig), KEYS.rig_to_host),   # other direction
    ("auth", encode_frame(GOOD_FRAME, HS), KEYS.rig_to_host),                 # handshake key
    ("auth", by_hand(FRAME_TYPE, frame_payload(), incompat=1, key=bytes(32)), KEYS.rig_to_host),
    ("range", by_hand(FRAME_TYPE, frame_payload(encoder_count=2**24)), None),
]


@pytest.mark.parametrize("reason, data, key", REJECTS)
def test_each_decoder_reject_reason_is_reachable(reason, data, key):
    result = decode_frame(data, key)
    assert isinstance(result, Reject) and result.reason == reason, result
    assert result.detail


def test_a_command_read_with_the_frame_layout_fails_its_crc():
    """Two ends with different layouts reject each other: the seed is the layout's."""
    cmd = bytearray(by_hand(COMMAND_TYPE, command_payload()))
    cmd[3] = FRAME_TYPE
    padded = bytes(cmd[:30]) + bytes(12) + struct.pack(
        "<I", zlib.crc32(bytes(cmd[:30]) + bytes(12), zlib.crc32(COMMAND_TEXT)))
    assert decode_frame(padded).reason == "crc"


def test_tampered_mac_with_a_fixed_crc_is_refused_as_auth():
    key = KEYS.host_to_rig
    data = bytearray(encode_command(GOOD_COMMAND, key))
    data[34] ^= 1
    assert decode_command(with_crc(bytes(data), COMMAND_TYPE), key).reason == "auth"
    tampered = bytearray(encode_command(GOOD_COMMAND, key))
    tampered[26] ^= 1  # dac_code changed, MAC left alone, CRC made to fit
    assert decode_command(with_crc(bytes(tampered), COMMAND_TYPE), key).reason == "auth"
    moved = bytearray(encode_command(GOOD_COMMAND, key))
    moved[6] ^= 1      # another session id, MAC left alone, CRC made to fit
    assert decode_command(with_crc(bytes(moved), COMMAND_TYPE), key).reason == "auth"


def test_guard_and_transport_reasons():
    guard = ReplayGuard()
    assert guard.check(1, 10) == Accepted(gap=0, first=True)
    assert guard.check(1, 10).reason == "duplicate"
    assert guard.check(3, 30) == Accepted(gap=1)
    assert guard.check(2, 20).reason == "out_of_order"
    assert guard.check(4, 30).reason == "stale"
    peer = parse_rig_url("udp://127.0.0.1:9000")
    assert check_source(("127.0.0.1", 9000), peer) is None
    assert check_source(("127.0.0.2", 9000), peer).reason == "source"
    assert check_source(("127.0.0.1", 9001), peer).reason == "source"
    assert check_source(("not an address", 9000), peer).reason == "source"
    assert check_source((str(MAPPED_LOOPBACK), 9000), peer) is None
    with pytest.raises(ValueError, match="reason"):
        Reject("bogus", "")


# --- what `range` covers, field by field ---------------------------------------------------------

FRAME_RANGE = [
    dict(encoder_count=2**24), dict(encoder_count=2**32 - 1),
    dict(adc_c1=2048), dict(adc_c1=-2049), dict(adc_c3=2048), dict(adc_c3=-32768),
    dict(dac_code=2048, status=int(S.DRIVE_ENABLED)), dict(dac_code=-2049, status=1),
    dict(status=1 << 6), dict(status=1 << 15),
    dict(status=int(S.WATCHDOG_TRIPPED | S.DRIVE_ENABLED)),
    dict(dac_code=5),                                               # disabled, torque applied
    dict(status=int(S.COMMAND_APPLIED)),                            # disabled, "applied"
    dict(status=int(S.DRIVE_ENABLED | S.OBSERVE_MODE | S.COMMAND_APPLIED)),
    dict(status=int(S.FAULT_INJECTED)),                             # a fault off the emulator
    dict(reference_sectors=1),                                      # reference outside observe
    dict(command_sequence=3, dac_code=5, status=int(S.DRIVE_ENABLED)),   # sequence, not applied
]
COMMAND_RANGE = [dict(dac_code=2048), dict(dac_code=-2049), dict(command_bits=1 << 3),
                 dict(command_bits=int(CommandBits.ENABLE | CommandBits.STOP))]


@pytest.mark.parametrize("changes", FRAME_RANGE)
def test_frame_fields_out_of_range(changes):
    result = decode_frame(by_hand(FRAME_TYPE, frame_payload(**changes)))
    assert isinstance(result, Reject) and result.reason == "range", result
    field = next(iter(changes)) if len(changes) == 1 else None
    if field in ("encoder_count", "adc_c1", "adc_c3", "reference_sectors"):
        assert field in result.detail
    if "command_sequence" in changes:
        assert "command_sequence" in result.detail
    frame = replace(decode_frame(by_hand(FRAME_TYPE, frame_payload())), **changes)
    with pytest.raises(MessageRangeError, match=r"frame\.") as info:
        encode_frame(frame)
    assert isinstance(info.value, TwinError)


@pytest.mark.parametrize("changes", COMMAND_RANGE)
def test_command_fields_out_of_range(changes):
    result = decode_command(by_hand(COMMAND_TYPE, command_payload(**changes)))
    assert isinstance(result, Reject) and result.reason == "range", result
    command = replace(GOOD_COMMAND, **changes)
    with pytest.raises(MessageRangeError, match=r"command\.(dac_code|command_bits)"):
        encode_command(command)


@pytest.mark.parametrize("reason", [0, 2, 65535])
def test_a_refuse_with_an_unknown_reason_is_out_of_range(reason):
    data = by_hand(REFUSE_TYPE, (HOST_NONCE, reason), session=0)
    result = decode(data, HOST_READS, lambda t, s: None)
    assert result.reason == "range" and "refuse.reason" in result.detail
    with pytest.raises(MessageRangeError, match="refuse.reason"):
        encode(replace(REFUSE, reason=reason))


@pytest.mark.parametrize("msg, changes", [(HELLO, dict(host_nonce=bytes(15))),
                                          (CHALLENGE, dict(rig_nonce="x" * 16)),
                                          (HELLO, dict(session=2**32)),
                                          (GOOD_FRAME, dict(session=-1))])
def test_encoding_refuses_bad_nonces_and_sessions(msg, changes):
    with pytest.raises(MessageRangeError, match=next(iter(changes))):
        encode(replace(msg, **changes))


@pytest.mark.parametrize("changes", [dict(sequence=2**32), dict(sequence=-1),
                                     dict(clock_ns=2**64), dict(compat_flags=256),
                                     dict(command_sequence=2**32), dict(adc_c1=1.0)])
def test_encoding_refuses_values_outside_the_formats(changes):
    with pytest.raises(MessageRangeError, match=next(iter(changes))):
        encode_frame(replace(GOOD_FRAME, **changes))


def test_signal_chain_widths_must_match_the_protocol():
    cfg = load_signal_config(DEFAULT_SPEC_PATH)
    check_signal_config(cfg)
    for field in ("counter_bits", "adc_bits", "dac_bits"):
        with pytest.raises(SpecError, match=rf"signals\.{field}.*expected"):
            check_signal_config(replace(cfg, **{field: 16}))


# --- replay guard --------------------------------------------------------------------------------

def test_replay_gap_counts_skipped_sequence_numbers():
    guard = ReplayGuard()
    assert guard.check(100, 1).first
    assert guard.check(101, 2) == Accepted(gap=0)
    assert guard.check(105, 3) == Accepted(gap=3)
    for late in (102, 103, 104):
        assert guard.check(late, 4).reason == "out_of_order"
        assert guard.check(late, 4).reason == "duplicate"  # remembered once refused
    assert guard.last_sequence == 105


def test_replay_window_edge_and_stale():
    guard = ReplayGuard(window=64)
    guard.check(1000, 1)
    guard.check(1001, 2)
    assert guard.check(1001 - 63, 3).reason == "out_of_order"
    assert guard.check(1001 - 64, 3).reason == "stale"
    assert guard.check(1002, 2).reason == "stale"  # newer sequence, clock not newer
    assert guard.check(1002, 3) == Accepted(gap=0)


def test_replay_large_jump_keeps_the_window_small():
    guard = ReplayGuard()
    guard.check(0, 1)
    assert guard.check(2**31 - 1, 2) == Accepted(gap=2**31 - 2)
    assert guard.check(0, 3).reason == "stale"  # now 2^31 - 1 behind
    assert guard.check(2**31 - 1, 4).reason == "duplicate"


def test_replay_sequence_wraps():
    guard = ReplayGuard()
    guard.check(2**32 - 2, 1)
    assert guard.check(2**32 - 1, 2) == Accepted(gap=0)
    assert guard.check(0, 3) == Accepted(gap=0)
    assert guard.check(3, 4) == Accepted(gap=2)
    assert guard.check(2**32 - 1, 5).reason == "duplicate"
    assert guard.check(1, 5).reason == "out_of_order"
    assert guard.check(2**32 - 100, 5).reason == "stale"


def test_restarted_sender_needs_an_explicit_resync():
    guard = ReplayGuard()
    for k in range(1000):
        assert isinstance(guard.check(k, 5_000 + k), Accepted)
    restarted = [guard.check(k, 1 + k) for k in range(100)]
    assert all(isinstance(r, Reject) and r.reason == "stale" for r in restarted)
    assert "resync" in restarted[0].detail
    guard.resync()
    assert guard.check(100, 101) == Accepted(gap=0, first=True)
    assert guard.check(101, 102) == Accepted(gap=0)


def test_restart_near_the_last_sequence_is_refused_too():
    guard = ReplayGuard()
    for k in range(10):
        guard.check(k, 10**9 + k)
    assert guard.check(0, 1).reason == "duplicate"
    assert guard.check(11, 2).reason == "stale"  # newer sequence, clock went back


# --- keys ----------------------------------------------------------------------------------------

def _key_file(tmp_path, content, mode=0o600):
    path = tmp_path / "rig.key"
    path.write_bytes(content)
    path.chmod(mode)
    return path


@pytest.mark.parametrize("content", [EXAMPLE_KEY, EXAMPLE_KEY.hex().encode() + b"\n",
                                     b"  " + EXAMPLE_KEY.hex().upper().encode() + b"\r\n"])
def test_key_file_forms(tmp_path, content):
    key = load_key(_key_file(tmp_path, content))
    data = encode_command(GOOD_COMMAND, session_keys(key, HOST_NONCE, RIG_NONCE).host_to_rig)
    assert data == doc_hex("golden-command")
    assert encode(HELLO, handshake_key(key)) == doc_hex("golden-hello")
    assert EXAMPLE_KEY.hex() not in repr(key) and EXAMPLE_KEY.hex() not in str(key)
    assert repr(key) == f"AuthKey(fingerprint={KEY.fingerprint})"


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o620, 0o604, 0o602, 0o700 | 0o040])
def test_key_file_open_to_others_is_refused(tmp_path, mode):
    path = _key_file(tmp_path, EXAMPLE_KEY, mode)
    with pytest.raises(ProtocolConfigError, match=r"--key-file .*too open.*chmod 600") as info:
        load_key(path)
    assert isinstance(info.value, TwinError) and str(path) in str(info.value)


@pytest.mark.parametrize("content", [EXAMPLE_KEY[:31], EXAMPLE_KEY + b"\n", b"zz" * 32,
                                     EXAMPLE_KEY.hex()[:62].encode(), b""])
def test_key_file_content_refused_without_showing_it(tmp_path, content):
    with pytest.raises(ProtocolConfigError, match=r"--key-file .*32 raw bytes or 64") as info:
        load_key(_key_file(tmp_path, content))
    assert EXAMPLE_KEY.hex()[:16] not in str(info.value)


def test_key_file_missing_or_not_a_file(tmp_path):
    with pytest.raises(ProtocolConfigError, match="--key-file .*cannot read"):
        load_key(tmp_path / "absent.key")
    with pytest.raises(ProtocolConfigError, match="--rig-key .*expected a regular file, got a "
                                                  "directory"):
        load_key(tmp_path, argument="--rig-key")
    with pytest.raises(ProtocolConfigError, match="expected a regular file, got a character "
                                                  "device"):
        load_key("/dev/zero")


def test_a_fifo_or_a_socket_key_file_is_refused_without_waiting(tmp_path):
    """A FIFO with no writer: opening it for reading the ordinary way waits for a writer,
    deaf to signals.  The check runs in a child process, so that a wait would show as a child
    that did not end (its timeout is a guard against a hang, not a measure of speed)."""
    fifo = tmp_path / "rig.key"
    os.mkfifo(fifo, 0o600)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as unix:
        unix.bind(str(tmp_path / "sock.key"))
        code = ("import sys; from hil.endpoints import load_key\n"
                "for path in sys.argv[1:]:\n"
                "    try: load_key(path)\n"
                "    except Exception as exc: print(exc)\n")
        child = subprocess.run([sys.executable, "-c", code, str(fifo), str(tmp_path / "sock.key")],
                               capture_output=True, text=True, timeout=60)
    lines = child.stdout.splitlines()
    assert child.returncode == 0, child.stderr
    assert lines == [f"--key-file {fifo}: expected a regular file, got a FIFO (named pipe)",
                     f"--key-file {tmp_path / 'sock.key'}: expected a regular file, got a socket "
                     "or a device without a driver"]


# --- endpoints -----------------------------------------------------------------------------------

def test_loopback_endpoints_need_no_key():
    for url in ("udp://127.0.0.1:9000", "udp://127.3.2.1:1", "udp://localhost:9000",
                "udp://LOCALHOST:9000", f"udp://[{LOOPBACK_V6}]:9000",
                f"udp://[{MAPPED_LOOPBACK}]:9000"):
        endpoint = parse_rig_url(url)
        assert endpoint.is_loopback, url
        check_endpoint(endpoint, None, purpose="bind")
        check_endpoint(endpoint, None, purpose="send")
    assert parse_rig_url("udp://localhost:9000").sockaddr == ("127.0.0.1", 9000)
    check_endpoint(parse_rig_url("udp://127.0.0.1:0"), None, purpose="bind")


@pytest.mark.parametrize("address", [NON_LOOPBACK_V4, NON_LOOPBACK_V6, ipaddress.IPv4Address(0)])
@pytest.mark.parametrize("purpose", ["bind", "send"])
def test_non_loopback_needs_a_key_at_configuration_time(address, purpose):
    host = f"[{address}]" if address.version == 6 else str(address)
    url = f"udp://{host}:9000"
    endpoint = parse_rig_url(url)
    assert endpoint == Endpoint(url, address, 9000) and not endpoint.is_loopback
    if purpose == "send" and address.is_unspecified:
        with pytest.raises(ProtocolConfigError, match="unspecified"):
            check_endpoint(endpoint, KEY, purpose=purpose)
        return
    with pytest.raises(ProtocolConfigError,
                       match=rf"^--rig {re.escape(url)}: .*not a loopback.*needs --key-file$"):
        check_endpoint(endpoint, None, purpose=purpose)
    check_endpoint(endpoint, KEY, purpose=purpose)


def test_endpoint_messages_name_the_argument():
    endpoint = parse_rig_url(f"udp://{NON_LOOPBACK_V4}:9000", argument="--listen")
    with pytest.raises(ProtocolConfigError, match=r"^--listen .*needs --rig-key$"):
        check_endpoint(endpoint, None, purpose="bind", argument="--listen",
                       key_argument="--rig-key")
    with pytest.raises(ProtocolConfigError, match="port 0"):
        check_endpoint(parse_rig_url("udp://127.0.0.1:0"), None, purpose="send")


@pytest.mark.parametrize("url, match", [
    ("udp://rig.example.org:9000", "not an IP address.*not looked up"),
    ("udp://myrig:9000", "not an IP address"),
    ("udp://127.1:9000", "not an IP address"),
    ("tcp://127.0.0.1:9000", "scheme 'tcp'"),
    ("127.0.0.1:9000", "expected udp://"),
    ("udp://127.0.0.1", "no port"),
    ("udp://127.0.0.1:", "no port"),
    ("udp://:9000", "no host"),
    ("udp://127.0.0.1:70000", "expected udp://"),
    ("udp://127.0.0.1:nine", "expected udp://"),
    ("udp://127.0.0.1:9000/path", "nothing else"),
    ("udp://user@127.0.0.1:9000", "nothing else"),
    ("udp://127.0.0.1:9000?x=1", "nothing else"),
    ("udp://127.0.0.1:9000 ", "expected udp://"),
    ("udp://[127.0.0.1:9000", "expected udp://"),
])
def test_bad_urls_refused_with_the_argument_and_value(url, match):
    with pytest.raises(ProtocolConfigError, match=match) as info:
        parse_rig_url(url)
    assert str(info.value).startswith("--rig ") and url.strip() in str(info.value)


# --- fuzz ----------------------------------------------------------------------------------------

def test_fuzz_never_raises_and_every_datagram_is_counted():
    rng = random.Random(20030947)
    valid = [encode(m, k) for m in (*FRAMES, *COMMANDS, *HANDSHAKE) for k in (None, HS)]
    n_per_kind, counts, flipped_accepted = 3000, Counter(), 0
    for kind in ("random", "truncated", "flipped", "refitted"):
        for _ in range(n_per_kind):
            base = rng.choice(valid)
            if kind == "random":
                data = rng.randbytes(rng.randrange(0, 2 * MAX_DATAGRAM_BYTES))
            elif kind == "truncated":
                data = base[:rng.randrange(0, len(base))]
            elif kind == "flipped":
                bad = bytearray(base)
                for _ in range(rng.randint(1, 4)):
                    bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
                data = bytes(bad)
            else:  # random payload behind a valid header, CRC made to fit: reaches `range`
                msg_type = base[3]
                body = base[:22] + rng.randbytes(len(base) - 26)
                data = with_crc(body + b"\0\0\0\0", msg_type)
            for reads in (HOST_READS, RIG_READS):
                for key in (None, HS):
                    result = decode(data, reads, lambda t, s: key)
                    if isinstance(result, Reject):
                        counts[result.reason] += 1
                    else:
                        counts["accepted"] += 1
                        flipped_accepted += kind == "flipped" and data not in valid
    assert sum(counts.values()) == 4 * n_per_kind * 4
    assert flipped_accepted == 0
    assert set(counts) - {"accepted"} <= set(REJECT_REASONS)
    for reason in ("size", "magic", "type", "crc", "unauthenticated", "auth", "range"):
        assert counts[reason] > 0, counts
