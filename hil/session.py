"""Opening a session of the rig link: the handshake's two ends, as pure state.

docs/protocol.md, section 5.  A host opens a session with a hello carrying a fresh nonce; the
rig answers with a challenge (the new session's id, the host's nonce echoed, a fresh nonce of
its own) or, while another host's session is live, a refusal (``busy``); the host answers the
challenge, and the rig's first frame of the session confirms it.  Both ends derive the
session's keys from the shared key and both nonces (:mod:`hil.session_keys`), so that no
datagram of an earlier session, nor a recorded handshake, opens or enters a later one.

- :class:`HostHandshake`: the host's side (used by :class:`hil.link.RigLink`).
- :class:`RigHandshake`: the rig's side up to an opened session: the challenges pending, by
  sender (used by :class:`hil.emulator_intake.CommandIntake`, which keeps the live session).

No sockets and no clocks: callers pass their clock readings (ns) and send what is returned.
Each ``*_key`` method is a ``key_for`` of :func:`hil.protocol.decode`: the key a datagram's MAC
must verify with (None on an unkeyed link) or the :class:`~hil.protocol.Reject` that refuses it.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable
from dataclasses import dataclass

from hil.protocol import (CHALLENGE_TYPE, FRAME_TYPE, NONCE_BYTES, REFUSE_TYPE, Answer,
                          Challenge, Hello, MessageKey, Refuse, RefuseReason, Reject, encode)
from hil.session_keys import SessionKeys, SharedKey, handshake_key, session_keys

CHALLENGE_TIMEOUT_S = 1.0
"""A challenge not answered within this long (s) is forgotten: a later answer is ``session``."""
MAX_PENDING = 16
"""Challenges a rig keeps pending at most, one per sender; a new one evicts the oldest."""

_NS = 1_000_000_000
_SPAN = 2**32

RandomBytes = Callable[[int], bytes]


def sender_key(sender: tuple) -> tuple:
    """The (host, port) of a ``recvfrom`` address (IPv6's flow and scope fields dropped)."""
    return tuple(sender[:2])


class HostHandshake:
    """The host's side: a nonce per opening, the challenge answered, the session's keys.

    Parameters
    ----------
    key : SharedKey, optional
        The shared key; without it nothing is authenticated (loopback only).
    random_bytes : callable
        ``random_bytes(n)``: n fresh random bytes (:func:`secrets.token_bytes`).

    Attributes
    ----------
    session : int or None
        The id of the session last answered (its frames are the ones taken), None before.
    keys : SessionKeys
        That session's keys.
    established : bool
        Whether a frame of that session has verified (the rig's confirmation): from then on
        challenges and refusals are refused as ``session``.
    refusal : Refuse or None
        The last refusal of this opening's hello.
    n_hellos : int
        Hellos made since construction.
    """

    def __init__(self, key: SharedKey | None = None, *,
                 random_bytes: RandomBytes = secrets.token_bytes) -> None:
        self._key, self._handshake_key = key, handshake_key(key)
        self._random = random_bytes
        self.host_nonce: bytes | None = None
        self.session: int | None = None
        self.keys = SessionKeys(None, None)
        self._rig_nonce = b""
        self.established = False
        self.refusal: Refuse | None = None
        self.n_hellos = 0

    def begin(self) -> None:
        """Start an opening: a fresh nonce; the previous session is forgotten."""
        self.host_nonce = self._random(NONCE_BYTES)
        self.session, self.keys, self._rig_nonce = None, SessionKeys(None, None), b""
        self.established, self.refusal = False, None

    def hello(self, clock_ns: int) -> bytes:
        """The hello datagram of this opening (numbered by :attr:`n_hellos`)."""
        if self.host_nonce is None:
            raise RuntimeError("begin() an opening before saying hello")
        data = encode(Hello(self.n_hellos % _SPAN, clock_ns, self.host_nonce),
                      self._handshake_key)
        self.n_hellos += 1
        return data

    def key_for(self, msg_type: int, session: int) -> MessageKey | Reject | None:
        """``key_for`` of the host's datagrams (frames, challenges, refusals)."""
        if msg_type == FRAME_TYPE:
            if self.session is None or session != self.session:
                expected = (f"{self.session:#010x}" if self.session is not None
                            else "none (no challenge answered)")
                return Reject("session", f"a frame of session {session:#010x}, expected "
                              f"{expected}")
            return self.keys.rig_to_host
        name = "challenge" if msg_type == CHALLENGE_TYPE else "refusal"
        if self.host_nonce is None or self.established:
            return Reject("session", f"a {name} while no hello is outstanding")
        if msg_type == REFUSE_TYPE and session != 0:
            return Reject("session", f"a refusal carries session 0, got {session:#010x}")
        if msg_type == CHALLENGE_TYPE and session == 0:
            return Reject("session", "a challenge carries its new session's id, got 0")
        return self._handshake_key

    def answer(self, challenge: Challenge, clock_ns: int) -> bytes | Reject:
        """The answer to ``challenge`` (verified by :meth:`key_for`'s key), which makes its
        session the one whose frames are taken; ``session`` when it echoes another nonce,
        ``duplicate`` when it is the challenge answered last."""
        if challenge.host_nonce != self.host_nonce:
            return Reject("session", "a challenge to another hello (not this opening's nonce)")
        if (challenge.session, challenge.rig_nonce) == (self.session, self._rig_nonce):
            return Reject("duplicate", "a challenge answered already (the rig repeated it for "
                          "a repeated hello)")
        self.session, self._rig_nonce = challenge.session, challenge.rig_nonce
        self.keys = session_keys(self._key, challenge.host_nonce, challenge.rig_nonce)
        return encode(Answer(0, clock_ns, challenge.host_nonce, challenge.rig_nonce,
                             session=challenge.session), self.keys.host_to_rig)

    def refused(self, refuse: Refuse) -> Reject | None:
        """Record ``refuse`` if it refuses this opening's hello; else ``session``."""
        if refuse.host_nonce != self.host_nonce:
            return Reject("session", "a refusal of another hello (not this opening's nonce)")
        self.refusal = refuse
        return None

    def confirm(self) -> None:
        """A frame of the answered session verified: the session is established."""
        self.established = True


@dataclass(frozen=True)
class Pending:
    """A challenge the rig sent and waits the answer of: its session, nonces, keys, when."""

    session: int
    host_nonce: bytes
    rig_nonce: bytes
    keys: SessionKeys
    t_ns: int


class RigHandshake:
    """The rig's side up to an opened session: challenges out, answers checked.

    Parameters
    ----------
    key : SharedKey, optional
        The shared key; without it nothing is authenticated (loopback only).
    random_bytes : callable
        ``random_bytes(n)``: n fresh random bytes (:func:`secrets.token_bytes`).
    challenge_timeout_s : float
        See :data:`CHALLENGE_TIMEOUT_S`.
    max_pending : int
        See :data:`MAX_PENDING`.

    Notes
    -----
    The state is the table of pending challenges, one per sender, at most ``max_pending``: a
    hello costs the rig one entry and one reply, never a session; a flood of hellos evicts
    challenges but never touches the live session (DTLS's cookie exchange keeps a server from
    committing to a client before it proved it can receive; here only an answer commits).
    """

    def __init__(self, key: SharedKey | None = None, *,
                 random_bytes: RandomBytes = secrets.token_bytes,
                 challenge_timeout_s: float = CHALLENGE_TIMEOUT_S,
                 max_pending: int = MAX_PENDING) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self._key, self._handshake_key = key, handshake_key(key)
        self._random = random_bytes
        self.challenge_timeout_ns = round(challenge_timeout_s * _NS)
        self.max_pending = max_pending
        self._pending: dict[tuple, Pending] = {}
        self.n_sent = 0

    @property
    def pending(self) -> dict[tuple, Pending]:
        """The challenges waiting for an answer, by sender (host, port)."""
        return dict(self._pending)

    def hello_key(self, session: int) -> MessageKey | Reject | None:
        """``key_for`` of a hello: the handshake key, or ``session`` unless session 0."""
        if session != 0:
            return Reject("session", f"a hello carries session 0, got {session:#010x}")
        return self._handshake_key

    def challenge(self, hello: Hello, sender: tuple, now_ns: int, clock_ns: int,
                  taken: frozenset[int] = frozenset()) -> bytes:
        """The challenge answering ``hello`` from ``sender``, kept pending (it replaces the
        sender's previous one); its session id is fresh, nonzero and not in ``taken``.

        A hello repeating the nonce of the sender's pending challenge (a retry whose challenge
        was lost, or that crossed it) gets that same challenge again, its time unchanged.
        """
        self._expire(now_ns)
        where = sender_key(sender)
        repeated = self._pending.pop(where, None)
        if repeated is not None and repeated.host_nonce == hello.host_nonce:
            self._pending[where] = repeated          # a repeated hello: the same challenge
            return self._reply(Challenge(self.n_sent % _SPAN, clock_ns, repeated.host_nonce,
                                         repeated.rig_nonce, session=repeated.session))
        if len(self._pending) >= self.max_pending:
            del self._pending[min(self._pending, key=lambda s: self._pending[s].t_ns)]
        in_use = taken | {p.session for p in self._pending.values()} | {0}
        session = 0
        while session in in_use:
            session = int.from_bytes(self._random(4), "little")
        rig_nonce = self._random(NONCE_BYTES)
        self._pending[where] = Pending(session, hello.host_nonce, rig_nonce,
                                       session_keys(self._key, hello.host_nonce, rig_nonce),
                                       now_ns)
        return self._reply(Challenge(self.n_sent % _SPAN, clock_ns, hello.host_nonce,
                                     rig_nonce, session=session))

    def refuse(self, hello: Hello, clock_ns: int, reason: RefuseReason) -> bytes:
        """The refusal of ``hello`` for ``reason``."""
        return self._reply(Refuse(self.n_sent % _SPAN, clock_ns, hello.host_nonce, reason))

    def answer_key(self, session: int, sender: tuple, now_ns: int) -> MessageKey | Reject | None:
        """``key_for`` of an answer: the host -> rig key of the sender's pending challenge, or
        ``session`` when none is pending to it under ``session`` (never sent, answered
        already, replaced, expired or evicted)."""
        self._expire(now_ns)
        pending = self._pending.get(sender_key(sender))
        if pending is None or pending.session != session:
            return Reject("session", f"an answer for session {session:#010x}: no challenge of "
                          "that session is pending to its sender")
        return pending.keys.host_to_rig

    def complete(self, answer: Answer, sender: tuple) -> Pending | Reject:
        """The challenge ``answer`` (verified with :meth:`answer_key`'s key) completes, no
        longer pending; ``session`` when its nonces are not that challenge's."""
        where = sender_key(sender)
        pending = self._pending.get(where)
        if pending is None or pending.session != answer.session:
            return Reject("session", "no challenge pending for this answer")
        if (answer.host_nonce, answer.rig_nonce) != (pending.host_nonce, pending.rig_nonce):
            return Reject("session", "an answer to another challenge (its nonces differ)")
        del self._pending[where]
        return pending

    def _expire(self, now_ns: int) -> None:
        limit = now_ns - self.challenge_timeout_ns
        for where in [w for w, p in self._pending.items() if p.t_ns < limit]:
            del self._pending[where]

    def _reply(self, msg: Challenge | Refuse) -> bytes:
        self.n_sent += 1
        return encode(msg, self._handshake_key)
