"""MAVLink 2 message signing: a 32-byte secret key, per-link timestamps, explicit verification.

A signed frame ends with a 13-byte block: ``link_id`` (1 byte), a 48-bit timestamp in 10 us
units since 2015-01-01T00:00:00Z (6 bytes), and the first 6 bytes of
``sha256(key + header + payload + crc + link_id + timestamp)``.

The key comes from a file or an environment variable, hex encoded, never from code
(:func:`load_key`, :func:`configured_key`). :class:`Signing` is the frozen configuration a
:class:`protocol.codec.Codec` takes; :class:`SignatureChecker` is the receive-side state.

Verification is done here rather than by pymavlink: pymavlink's ``allow_unsigned_callback``
also lets through frames whose signature is *wrong*, and it records a stream's timestamp before
checking the signature, so a forged frame could push a stream's timestamp forward.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import os
import secrets
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from pdg_errors import ConfigError
from protocol.errors import DecodeError
from protocol.private_files import require_private_file

KEY_BYTES = 32
DEFAULT_KEY_ENV = "PDG_MAVLINK_KEY"
SIGNATURE_BLOCK_LEN = 13
SIGNATURE_LEN = 6
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
_TIMESTAMP_MAX = (1 << 48) - 1
FUTURE_WINDOW_S = 2.0
"""How far ahead of the receiver's clock a signing timestamp may be: wall clocks of one machine
agree, and NTP keeps machines within milliseconds; a sender's counter runs ahead of its clock
only by one 10 us tick per frame sent in the same tick."""


@dataclass(frozen=True)
class Signing:
    """Signing configuration for one link.

    ``key``: the 32-byte secret. ``link_id``: this end's link id (0..255), part of every signed
    frame. ``clock``: wall clock in Unix seconds, seeding outgoing timestamps and bounding
    received ones (injectable for tests). ``new_stream_window_s``: a stream not seen before is
    accepted only if its timestamp is at most this far behind ``clock`` (the spec's one minute),
    so frames recorded long ago cannot be replayed to a freshly started receiver.
    ``future_window_s``: no frame is accepted whose timestamp is more than this far ahead of
    ``clock`` (our addition to the spec, which sets no upper bound), so one frame stamped far
    ahead can never lock its stream: the most a key holder can push a stream ahead is this
    window, which the sender's own clock overtakes within it.
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    clock: Callable[[], float] = field(default=time.time, compare=False)
    new_stream_window_s: float = 60.0
    future_window_s: float = FUTURE_WINDOW_S

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes) or len(self.key) != KEY_BYTES:
            raise ValueError(f"signing key must be {KEY_BYTES} bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id {self.link_id} must be in 0..255")
        if not self.new_stream_window_s >= 0.0:
            raise ValueError("new_stream_window_s must be >= 0")
        if not self.future_window_s >= 0.0:
            raise ValueError("future_window_s must be >= 0")

    def signature(self, signed_part: bytes) -> bytes:
        """:func:`signature_of` with this key: the 6-byte signature of ``signed_part``, from a
        copy of a SHA-256 state that has already taken in the key."""
        digest = _keyed_sha256(self.key).copy()
        digest.update(signed_part)
        return digest.digest()[:SIGNATURE_LEN]

    def timestamp_now(self) -> int:
        """The clock as a signing timestamp: 10 us units since 2015-01-01, clamped to 48 bits."""
        units = int((self.clock() - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S)
        return min(max(units, 0), _TIMESTAMP_MAX)


@functools.lru_cache(maxsize=64)
def _keyed_sha256(key: bytes) -> hashlib._Hash:
    """SHA-256 that has taken in ``key``; never updated itself, only copied."""
    return hashlib.sha256(key)


def signature_of(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of ``signed_part`` (the frame up to and including the timestamp)."""
    return hashlib.sha256(key + signed_part).digest()[:SIGNATURE_LEN]


_BLOCK = struct.Struct("<BIH")  # link id, then the 48-bit timestamp as 32 + 16 bits


def signature_block(frame: bytes) -> tuple[int, int]:
    """``(link_id, timestamp)`` of a signed frame's trailing signature block."""
    link_id, low, high = _BLOCK.unpack_from(frame, len(frame) - SIGNATURE_BLOCK_LEN)
    return link_id, low | (high << 32)


class SignatureChecker:
    """Receive-side signing state: verifies signatures and rejects replays.

    A frame is accepted only if it is signed, its signature matches, its timestamp is at most
    ``future_window_s`` ahead of the clock, and newer than the last accepted one of its stream, a
    stream being (system id, component id, link id). The stream's timestamp is recorded only
    after the signature has been verified.
    """

    def __init__(self, signing: Signing) -> None:
        self._signing = signing
        self._last: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes, signed: bool, system_id: int, component_id: int) -> None:
        """Raise :class:`DecodeError` ``unsigned``, ``bad_signature``, ``future`` or
        ``replay``."""
        if not signed:
            raise DecodeError("unsigned", f"from {system_id}/{component_id}")
        expected = self._signing.signature(frame[:-SIGNATURE_LEN])
        if not hmac.compare_digest(expected, frame[-SIGNATURE_LEN:]):
            raise DecodeError("bad_signature", f"from {system_id}/{component_id}")
        link_id, timestamp = signature_block(frame)
        now = self._signing.timestamp_now()
        ahead = int(self._signing.future_window_s * TIMESTAMP_UNITS_PER_S)
        if timestamp > now + ahead:
            raise DecodeError(
                "future",
                f"from {system_id}/{component_id}: timestamp "
                f"{(timestamp - now) / TIMESTAMP_UNITS_PER_S:.3g} s ahead of this clock",
            )
        stream = (system_id, component_id, link_id)
        last = self._last.get(stream)
        if last is None:
            window = int(self._signing.new_stream_window_s * TIMESTAMP_UNITS_PER_S)
            if timestamp + window < now:
                raise DecodeError("replay", f"new stream {stream} starts too far in the past")
        elif timestamp <= last:
            raise DecodeError("replay", f"stream {stream} timestamp {timestamp} <= {last}")
        self._last[stream] = timestamp


def parse_key(text: str, source: str | None = None) -> bytes:
    """A key from its hex text (64 hex digits; surrounding whitespace ignored)."""
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ConfigError("signing_key", "not hex", source) from None
    if len(key) != KEY_BYTES:
        raise ConfigError("signing_key", f"must be {KEY_BYTES} bytes, got {len(key)}", source)
    return key


def configured_key(
    path: str | os.PathLike[str] | None = None,
    env: str = DEFAULT_KEY_ENV,
    *,
    environ: Mapping[str, str] | None = None,
) -> bytes | None:
    """The key from ``path`` if given, else from the environment variable ``env``, else None.

    A key file that its group or others may access is refused (:mod:`protocol.private_files`).
    ``environ`` defaults to :data:`os.environ`; pass a mapping in tests.
    """
    if path is not None:
        source = str(path)
        require_private_file(path, "signing_key")
        try:
            text = Path(path).read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError("signing_key", f"cannot read key file: {exc}", source) from None
        return parse_key(text, source)
    value = (os.environ if environ is None else environ).get(env)
    if value is None or not value.strip():
        return None
    return parse_key(value, f"${env}")


def load_key(
    path: str | os.PathLike[str] | None = None,
    env: str = DEFAULT_KEY_ENV,
    *,
    environ: Mapping[str, str] | None = None,
) -> bytes:
    """Like :func:`configured_key`, but a missing key is a :class:`ConfigError`."""
    key = configured_key(path, env, environ=environ)
    if key is None:
        raise ConfigError("signing_key", f"no key file given and ${env} is not set")
    return key


def generate_key() -> str:
    """A fresh random key as hex, for a key file or the environment."""
    return secrets.token_hex(KEY_BYTES)
