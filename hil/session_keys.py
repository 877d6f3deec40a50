"""The keys of the rig link: HKDF-SHA256 from the shared key to the handshake's and each
session's MAC keys.

docs/protocol.md, section 5.2.  The shared key (a key file, :class:`hil.endpoints.AuthKey`)
never MACs a datagram itself: the handshake's messages carry an HMAC-SHA256 with
``K_hs = HKDF(K, salt = "", info = "fourbar-rig/2 handshake")``, and a session's with one of
its two direction keys, ``HKDF(K, salt = host_nonce || rig_nonce, info = "fourbar-rig/2
session")`` split into host -> rig and rig -> host halves.  Fresh nonces from both ends make
every session's keys new: a datagram recorded in an earlier session never verifies in a later
one (ISO/IEC 9798-2's three-pass mutual authentication, with RFC 5869's key derivation).
Standard library only (``hmac``, ``hashlib``).
"""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Protocol

KEY_BYTES = 32
"""Length of every key (bytes): that of the HMAC-SHA256 digest."""
HANDSHAKE_INFO = b"fourbar-rig/2 handshake"
SESSION_INFO = b"fourbar-rig/2 session"
_HASH_BYTES = 32


def hkdf_sha256(salt: bytes, ikm: bytes, info: bytes, length: int) -> bytes:
    """HKDF with HMAC-SHA256 (RFC 5869): extract, then expand to ``length`` bytes.

    An empty ``salt`` is taken as 32 zero bytes (RFC 5869, section 2.2).
    """
    if not 0 < length <= 255 * _HASH_BYTES:
        raise ValueError(f"length must be in [1, {255 * _HASH_BYTES}], got {length}")
    prk = hmac.digest(salt or bytes(_HASH_BYTES), ikm, "sha256")
    okm, block = b"", b""
    for counter in range(1, -(-length // _HASH_BYTES) + 1):
        block = hmac.digest(prk, block + info + bytes([counter]), "sha256")
        okm += block
    return okm[:length]


class SharedKey(Protocol):
    """What a long-term key offers: HKDF from it (:meth:`hil.endpoints.AuthKey.derive`)."""

    def derive(self, salt: bytes, info: bytes, length: int) -> bytes: ...


class MacKey:
    """A derived 32-byte HMAC-SHA256 key (a :class:`hil.protocol.MessageKey`); its ``repr``
    never shows it."""

    __slots__ = ("_secret",)

    def __init__(self, secret: bytes) -> None:
        if not isinstance(secret, bytes) or len(secret) != KEY_BYTES:
            raise ValueError(f"expected a key of {KEY_BYTES} bytes")
        self._secret = secret

    def mac(self, data: bytes | memoryview) -> bytes:
        """HMAC-SHA256 of ``data`` (32 bytes)."""
        return hmac.digest(self._secret, data, "sha256")

    def verify(self, data: bytes | memoryview, tag: bytes | memoryview) -> bool:
        """Whether ``tag`` is the MAC of ``data`` (constant-time comparison)."""
        return hmac.compare_digest(self.mac(data), bytes(tag))

    def __repr__(self) -> str:
        return "MacKey(...)"


@dataclass(frozen=True)
class SessionKeys:
    """A session's two MAC keys: ``host_to_rig`` (its answer and commands) and ``rig_to_host``
    (its frames); both None on an unkeyed link."""

    host_to_rig: MacKey | None
    rig_to_host: MacKey | None


def handshake_key(key: SharedKey | None) -> MacKey | None:
    """``K_hs``: the key of hellos, challenges and refusals (None without a shared key)."""
    if key is None:
        return None
    return MacKey(key.derive(b"", HANDSHAKE_INFO, KEY_BYTES))


def session_keys(key: SharedKey | None, host_nonce: bytes, rig_nonce: bytes) -> SessionKeys:
    """The session's direction keys from the shared key and both nonces (section 5.2)."""
    if key is None:
        return SessionKeys(None, None)
    okm = key.derive(host_nonce + rig_nonce, SESSION_INFO, 2 * KEY_BYTES)
    return SessionKeys(MacKey(okm[:KEY_BYTES]), MacKey(okm[KEY_BYTES:]))
