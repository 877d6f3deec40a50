"""Sessions of the rig link (hil.session, hil.emulator_intake) against docs/protocol.md, section 5.

Both ends in process, on a clock the test sets (ns): the rig's side is the emulator's
:class:`~hil.emulator_intake.CommandIntake`, the host's the link's
:class:`~hil.session.HostHandshake` with the decoder.  Every expected reason below is the one the
tables of section 4 give for the state the test has put the ends in.
"""

import random
import struct
import zlib
from collections import Counter

import pytest

from hil.emulator_intake import PEER_TIMEOUT_S, CommandIntake
from hil.endpoints import AuthKey
from hil.protocol import (CHALLENGE_TYPE, COMMAND_TYPE, HOST_READS, REFUSE_TYPE, REJECT_REASONS, RIG_READS, Challenge,
                          Command, CommandBits, Frame, FrameStatus, Hello, Refuse, RefuseReason,
                          Reject, decode, encode, layout_text)
from hil.session import CHALLENGE_TIMEOUT_S, MAX_PENDING, HostHandshake

KEY = AuthKey(bytes(range(32)))
OTHER_KEY = AuthKey(bytes(range(1, 33)))
HOST, OTHER, ATTACKER = ("127.0.0.1", 40001), ("127.0.0.1", 40002), ("127.0.0.1", 40666)
MS = 1_000_000
PEER_TIMEOUT_NS = round(PEER_TIMEOUT_S * 1e9)


def seeded(seed):
    """A reproducible random source for nonces and session ids."""
    rng = random.Random(seed)
    return rng.randbytes


class Rig:
    """The rig's receiving side and what it sent back, on the test's clock."""

    def __init__(self, key, seed=1):
        self.replies = []
        self.intake = CommandIntake(key, send=lambda data, to: self.replies.append((data, to))
                                    or True, random_bytes=seeded(seed))

    def take(self, data, sender, now_ns):
        return self.intake.take(data, sender, now_ns)

    def frame(self, k, clock_ns):
        """Frame k of the live session (a disabled drive), as the rig encodes it."""
        return encode(Frame(k, clock_ns, 5, 0, 0, 0, 0, 0, FrameStatus.EMULATOR,
                            session=self.intake.session), self.intake.frame_key)

    def counted(self):
        """Datagrams taken or refused: accepted + challenges + sessions + rejected (10.5)."""
        i = self.intake
        return i.n_accepted + i.n_challenges + len(i.sessions) + sum(i.rejected.values())


class Host:
    """The host's side: its handshake, its command stream, the datagrams it sent."""

    def __init__(self, key, seed=2):
        self.handshake = HostHandshake(key, random_bytes=seeded(seed))
        self.sent = []
        self.sequence = 1
        self.clock_ns = 0

    def _clock(self, now_ns):
        self.clock_ns = max(now_ns, self.clock_ns + 1)
        return self.clock_ns

    def hello(self, now_ns):
        data = self.handshake.hello(self._clock(now_ns))
        self.sent.append(data)
        return data

    def read(self, data, now_ns):
        """The host's verdict on a datagram from the rig: a Frame, None (a challenge answered
        -- the answer is in ``sent`` -- or a refusal recorded) or a Reject."""
        msg = decode(data, HOST_READS, self.handshake.key_for)
        if isinstance(msg, Challenge):
            answer = self.handshake.answer(msg, self._clock(now_ns))
            if isinstance(answer, Reject):
                return answer
            self.sent.append(answer)
            self.sequence = 1
            return None
        if isinstance(msg, Refuse):
            return self.handshake.refused(msg)
        if isinstance(msg, Frame):
            self.handshake.confirm()
        return msg

    def command(self, now_ns, frame_sequence=0, code=0, bits=CommandBits(0)):
        data = encode(Command(self.sequence, self._clock(now_ns), frame_sequence, code, bits,
                              session=self.handshake.session), self.handshake.keys.host_to_rig)
        self.sequence += 1
        self.sent.append(data)
        return data


def open_session(rig, host, sender=HOST, now_ns=0):
    """hello -> challenge -> answer -> first frame, on the test's clock; the frame read."""
    host.handshake.begin()
    assert rig.take(host.hello(now_ns), sender, now_ns) is None
    challenge, to = rig.replies[-1]
    assert to == sender and challenge[3] == CHALLENGE_TYPE
    assert host.read(challenge, now_ns) is None
    assert rig.take(host.sent[-1], sender, now_ns + 1) is None      # the answer opens it
    frame = host.read(rig.frame(0, now_ns + 2), now_ns + 2)
    assert isinstance(frame, Frame) and host.handshake.established
    return frame


# --- opening ------------------------------------------------------------------------------------

@pytest.mark.parametrize("key", [None, KEY], ids=["plain", "keyed"])
def test_a_session_opens_with_three_datagrams_and_its_first_frame(key):
    rig, host = Rig(key), Host(key)
    open_session(rig, host)
    intake = rig.intake
    assert intake.peer.sockaddr == HOST and intake.session == host.handshake.session != 0
    assert [(s.peer.sockaddr, s.session, s.t_s, s.restart) for s in intake.sessions] == [
        (HOST, intake.session, 0.0, False)]
    # the answer is not a command: the host's first command is sequence 1 and counts
    command = rig.take(host.command(5 * MS, 0, 100, CommandBits.ENABLE), HOST, 5 * MS)
    assert (command.sequence, command.dac_code) == (1, 100)
    assert intake.n_accepted == 1 and intake.n_challenges == 1
    assert sum(intake.rejected.values()) == 0 and rig.counted() == intake.n_datagrams == 3
    if key is not None:   # every datagram authenticated: the codec refuses them without keys
        for data in host.sent:
            assert decode(data, RIG_READS, lambda t, s: None).reason == "auth"


def test_a_repeated_hello_gets_the_same_challenge_and_a_repeat_is_a_duplicate_at_the_host():
    """Section 5.4: a retry whose challenge crossed it; 5.3: the repeat is ``duplicate``."""
    rig, host = Rig(KEY), Host(KEY)
    host.handshake.begin()
    rig.take(host.hello(0), HOST, 0)
    rig.take(host.hello(100 * MS), HOST, 100 * MS)
    (first, _), (second, _) = rig.replies
    assert first[6:10] == second[6:10] and first[22:54] == second[22:54]   # session, nonces
    assert host.read(first, 101 * MS) is None
    assert host.read(second, 101 * MS).reason == "duplicate"
    assert rig.take(host.sent[-1], HOST, 102 * MS) is None and rig.intake.session is not None
    assert rig.intake.n_challenges == 2 and sum(rig.intake.rejected.values()) == 0


def test_pending_challenges_expire_are_replaced_and_are_bounded():
    rig, host = Rig(KEY), Host(KEY)
    host.handshake.begin()
    rig.take(host.hello(0), HOST, 0)
    assert host.read(rig.replies[-1][0], 0) is None
    late = round(CHALLENGE_TIMEOUT_S * 1e9) + 1
    assert rig.take(host.sent[-1], HOST, late) is None
    assert rig.intake.rejected["session"] == 1 and rig.intake.session is None   # expired
    strangers = [("127.0.0.1", 50000 + i) for i in range(MAX_PENDING + 1)]
    others = [Host(KEY, seed=10 + i) for i in range(MAX_PENDING + 1)]
    for i, (who, other) in enumerate(zip(strangers, others)):
        other.handshake.begin()
        rig.take(other.hello(late + i), who, late + i)
    assert len(rig.intake.handshake.pending) == MAX_PENDING
    assert strangers[0] not in rig.intake.handshake.pending        # the oldest went


# --- replay ---------------------------------------------------------------------------------------

def record_session(rig, host, n_commands=50):
    """A keyed session opened and driven for ``n_commands`` ticks; the host's datagrams (hello,
    answer, commands) as recorded on the wire, and the time of the last."""
    open_session(rig, host)
    for k in range(n_commands):
        now = (k + 1) * 2 * MS
        assert rig.take(host.command(now, k, 10 * k, CommandBits.ENABLE), HOST, now) is not None
    return list(host.sent), n_commands * 2 * MS


@pytest.mark.parametrize("pause_s, hello_fate", [(0.1, "busy"), (0.6, "challenge"),
                                                 (5.0, "challenge")])
@pytest.mark.parametrize("source", [ATTACKER, HOST], ids=["another-port", "peer-spoofed"])
def test_a_recorded_session_replayed_after_a_pause_changes_nothing(pause_s, hello_fate, source):
    """The v1 hijack: the host quiet for 0.6 s, its recorded hello and commands replayed."""
    rig, host = Rig(KEY), Host(KEY)
    recorded, last_ns = record_session(rig, host)
    intake = rig.intake
    session, peer, accepted = intake.session, intake.peer, intake.n_accepted
    now = last_ns + round(pause_s * 1e9)
    before = Counter(intake.rejected)
    for i, data in enumerate(recorded):
        assert rig.take(data, source, now + i) is None
    refused = Counter(intake.rejected) - before
    commands = recorded[2:]               # after the hello and the answer to the challenge
    if source == ATTACKER:
        expected = Counter({"source": len(commands), "session": 1})   # no challenge for it
        if hello_fate == "busy":
            expected["busy"] = 1
            assert rig.replies[-1][1] == ATTACKER and rig.replies[-1][0][3] == REFUSE_TYPE
    else:   # from the peer's own address: its hello is challenged, its commands the guard's
        expected = Counter({"duplicate": len(commands), "session": 1})
        hello_fate = "challenge"
    if hello_fate == "challenge":
        assert rig.replies[-1][1] == source and rig.replies[-1][0][3] == CHALLENGE_TYPE
    assert refused == expected
    assert (intake.session, intake.peer, intake.n_accepted) == (session, peer, accepted)
    assert len(intake.sessions) == 1
    # the host, back, carries on in its session
    assert rig.take(host.command(now + MS, 99, 5), HOST, now + MS).dac_code == 5


def test_a_recorded_session_replayed_into_a_restarted_rig_opens_nothing():
    rig, host = Rig(KEY), Host(KEY)
    recorded, _ = record_session(rig, host)
    restarted = Rig(KEY, seed=99)             # a new process: new nonces, nothing remembered
    for i, data in enumerate(recorded):
        assert restarted.take(data, ATTACKER, i) is None
    intake = restarted.intake
    assert intake.session is None and intake.sessions == [] and intake.n_accepted == 0
    assert intake.n_challenges == 1 and intake.rejected["session"] == 1           # the answer
    assert intake.rejected["source"] == len(recorded) - 2                         # commands


def test_an_earlier_sessions_datagrams_never_verify_in_a_later_one():
    """Same host, same address, a second reset: the first session's commands are refused as of
    another session; forced to carry the new id, they fail their MAC."""
    rig, host = Rig(KEY), Host(KEY)
    recorded, last_ns = record_session(rig, host)
    first = rig.intake.session
    open_session(rig, host, now_ns=last_ns + MS)
    assert rig.intake.session != first and rig.intake.sessions[-1].restart
    before = Counter(rig.intake.rejected)
    for data in recorded[2:]:
        rig.take(data, HOST, last_ns + 2 * MS)
        moved = bytearray(data)
        moved[6:10] = struct.pack("<I", rig.intake.session)
        body = bytes(moved[:-4])
        rig.take(body + struct.pack("<I", zlib.crc32(body, zlib.crc32(layout_text(COMMAND_TYPE)))),
                 HOST, last_ns + 2 * MS)
    assert Counter(rig.intake.rejected) - before == Counter(session=50, auth=50)


# --- strangers and second hosts -----------------------------------------------------------------

def test_a_second_host_is_refused_busy_while_the_session_lives():
    rig, host, second = Rig(KEY), Host(KEY), Host(KEY, seed=7)
    open_session(rig, host)
    second.handshake.begin()
    for now in (10 * MS, 400 * MS):
        rig.take(host.command(now), HOST, now)           # the peer heard: the session is live
        assert rig.take(second.hello(now + MS), OTHER, now + MS) is None
        refusal, to = rig.replies[-1]
        assert to == OTHER and second.read(refusal, now + MS) is None
    assert second.handshake.refusal.reason == RefuseReason.BUSY
    assert rig.intake.rejected["busy"] == 2 and rig.intake.peer.sockaddr == HOST
    # a stranger without the key: nothing it sends is taken, nothing is answered
    n_replies = len(rig.replies)
    stranger = Host(OTHER_KEY, seed=8)
    stranger.handshake.begin()
    rig.take(stranger.hello(500 * MS), ATTACKER, 500 * MS)
    assert rig.intake.rejected["auth"] == 1 and len(rig.replies) == n_replies
    # once the peer has been quiet for the peer timeout, a host with the key opens a session
    quiet = 400 * MS + PEER_TIMEOUT_NS
    open_session(rig, second, sender=OTHER, now_ns=quiet)
    assert rig.intake.peer.sockaddr == OTHER and len(rig.intake.sessions) == 2
    assert not rig.intake.sessions[-1].restart
    assert rig.take(host.command(quiet + 10 * MS), HOST, quiet + 10 * MS) is None
    assert rig.intake.rejected["source"] == 1


def test_the_host_takes_only_its_own_challenge():
    rig, host = Rig(KEY), Host(KEY)
    open_session(rig, host)
    old_challenge = rig.replies[0][0]
    old_refusal = Rig(KEY).intake.handshake.refuse(
        Hello(0, 0, host.handshake.host_nonce), 0, RefuseReason.BUSY)
    # established: challenges and refusals are no longer taken
    assert host.read(old_challenge, 10 * MS).reason == "session"
    assert host.read(old_refusal, 10 * MS).reason == "session"
    # a new opening: the old challenge and refusal echo another nonce
    host.handshake.begin()
    assert host.read(old_challenge, 20 * MS) == Reject(
        "session", "a challenge to another hello (not this opening's nonce)")
    assert host.read(old_refusal, 20 * MS).reason == "session"
    assert host.handshake.refusal is None and host.handshake.session is None
    # before any challenge is answered every frame is of another session
    assert host.read(rig.frame(1, 30 * MS), 30 * MS).reason == "session"


# --- fuzz ---------------------------------------------------------------------------------------

N_FUZZ = 20_000
_STATES = ("rig-idle", "rig-pending", "rig-live", "rig-quiet", "host-opening", "host-answered",
           "host-established")


def _fixed_crc(data: bytes, original_type: int) -> bytes:
    """``data`` with the CRC of its type's layout (of ``original_type`` for an unknown type;
    layout texts checked against the document by tests/test_protocol.py)."""
    body, msg_type = data[:-4], data[3] if 1 <= data[3] <= 6 else original_type
    return body + struct.pack("<I", zlib.crc32(body, zlib.crc32(layout_text(msg_type))))


def _ends_in(state: str):
    """Fresh ends put in ``state``; the datagrams each end reads there, valid and recorded."""
    i = _STATES.index(state)
    rig, host = Rig(KEY, seed=100 + i), Host(KEY, seed=200 + i)
    spare = Host(KEY, seed=5)
    spare.handshake.begin()
    hello = spare.hello(0)
    if state == "rig-idle":
        host.handshake.begin()
        return rig, host, "rig", [host.hello(0), hello]
    if state == "rig-pending":
        host.handshake.begin()
        rig.take(host.hello(0), HOST, 0)
        host.read(rig.replies[-1][0], 0)
        return rig, host, "rig", [host.sent[-1], hello]
    open_session(rig, host)
    commands = [host.command(k * MS, k, k) for k in range(1, 5)]
    for k, data in enumerate(commands[:2], start=1):
        rig.take(data, HOST, k * MS)
    if state in ("rig-live", "rig-quiet"):
        return rig, host, "rig", [*commands, host.sent[0], host.sent[1], hello]
    if state == "host-established":
        return rig, host, "host", [rig.frame(k, k * MS) for k in range(1, 4)] + [
            rig.replies[0][0]]
    host.handshake.begin()                       # a new opening, the rig challenges it
    rig.take(host.hello(10 * MS), HOST, 10 * MS)
    challenge = rig.replies[-1][0]
    refusal = rig.intake.handshake.refuse(Hello(0, 0, host.handshake.host_nonce), 0,
                                          RefuseReason.BUSY)
    if state == "host-answered":
        host.read(challenge, 10 * MS)
        rig.take(host.sent[-1], HOST, 11 * MS)
        return rig, host, "host", [rig.frame(9, 20 * MS), challenge, refusal]
    return rig, host, "host", [challenge, refusal, rig.frame(9, 20 * MS)]


def _mutate(rng: random.Random, data: bytes) -> tuple[bytes, str]:
    """One field or byte of ``data`` changed; its CRC fixed when the change is past the preamble
    (so that the datagram reaches the session rules and the MAC)."""
    kind = rng.choice(("field", "field", "field", "byte", "truncate", "extend", "random"))
    if kind == "random":
        return rng.randbytes(rng.randrange(0, 140)), kind
    if kind == "truncate":
        return data[:rng.randrange(0, len(data))], kind
    if kind == "extend":
        return data + rng.randbytes(rng.randrange(1, 80)), kind
    bad = bytearray(data)
    if kind == "byte":
        bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
        return bytes(bad), kind
    # a field: header (session, sequence, clock), payload bytes, or the MAC
    field = rng.choice(("session", "sequence", "clock", "payload", "mac", "flags", "type"))
    if field == "session":
        bad[6:10] = rng.choice((b"\0\0\0\0", b"\xff\xff\xff\xff", rng.randbytes(4)))
    elif field == "sequence":
        bad[10:14] = rng.randbytes(4)
    elif field == "clock":
        bad[14:22] = rng.randbytes(8)
    elif field == "payload":
        i = rng.randrange(22, len(bad) - 36)
        bad[i] ^= 1 << rng.randrange(8)
    elif field == "mac":
        bad[rng.randrange(len(bad) - 36, len(bad) - 4)] ^= 1 << rng.randrange(8)
    elif field == "flags":
        bad[4] = rng.choice((0, 2, 0x81, 0xFF))
    else:
        bad[3] = rng.choice((0, 1, 2, 3, 4, 5, 6, 7, 255))
    return _fixed_crc(bytes(bad), data[3]), kind


def test_fuzz_of_the_handshake_states():
    """>= 20,000 datagrams against both ends in every state: recorded valid datagrams replayed
    and every field of them changed (CRC made to fit).  Nothing raises; every datagram is
    counted once; without the key nothing changed is ever taken; no state changes but by a
    datagram the state's rules take (a recorded answer, hello or challenge)."""
    rng = random.Random(947)
    counts, n = Counter(), 0
    while n < N_FUZZ:
        for state in _STATES:
            rig, host, end, valid = _ends_in(state)
            now = 1_000 * MS if state == "rig-quiet" else 20 * MS
            session, peer = rig.intake.session, rig.intake.peer
            host_session = host.handshake.session
            n_before = rig.counted()
            for _ in range(200):
                data, kind = _mutate(rng, rng.choice(valid))
                sender = rng.choice((HOST, OTHER, ATTACKER))
                if end == "rig":
                    refused = sum(rig.intake.rejected.values())
                    rig.take(data, sender, now)
                    taken = sum(rig.intake.rejected.values()) == refused
                    if taken:                   # only unchanged bytes verify
                        assert data in valid, (state, kind)
                    reason = "taken" if taken else rig.intake.last_reject.reason
                else:
                    verdict = host.read(data, now)
                    if not isinstance(verdict, Reject):
                        assert data in valid, (state, kind)
                    reason = verdict.reason if isinstance(verdict, Reject) else "taken"
                counts[reason] += 1
                n += 1
            if end == "rig":
                assert rig.counted() - n_before == 200
                assert rig.intake.session in (session, rig.intake.sessions[-1].session if
                                              rig.intake.sessions else None)
                if rig.intake.session != session:            # only a valid answer opens one
                    assert state == "rig-pending" and peer is None
                elif peer is not None:
                    assert rig.intake.peer == peer
            else:
                assert host.handshake.session in (host_session, *(
                    int.from_bytes(v[6:10], "little") for v in valid if v[3] == CHALLENGE_TYPE))
    assert n >= N_FUZZ
    assert set(counts) - {"taken"} <= set(REJECT_REASONS)
    for reason in ("size", "magic", "version", "type", "flags", "crc", "source", "session",
                   "auth", "duplicate", "busy"):
        assert counts[reason] > 0, counts


def test_a_version_1_host_is_told_apart():
    """A v1 host's hello (a command answering frame 0, docs/protocol.md of v1): refused as
    ``version`` with the detail the emulator's summary shows."""
    v1_hello = bytes.fromhex("46 42 01 02 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00 00"
                             " 00 00 00 00")
    v1_hello += struct.pack("<I", zlib.crc32(v1_hello, zlib.crc32(
        b"fourbar-rig/1 command magic:2s version:B type:B incompat_flags:B compat_flags:B "
        b"sequence:I clock_ns:Q frame_sequence:I dac_code:h command_bits:H")))
    rig = Rig(None)
    assert rig.take(v1_hello, HOST, 0) is None and rig.replies == []
    assert rig.intake.last_reject == Reject("version", "protocol v1, this host speaks v2")
