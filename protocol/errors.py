"""Protocol-layer errors, part of the project's one exception tree (:mod:`pdg_errors`)."""

from pdg_errors import PdgError


class ProtocolError(PdgError):
    """Base of protocol-layer errors."""


class DecodeError(ProtocolError, ValueError):
    """A frame that cannot be decoded: bad bytes, bad CRC, bad signature, unknown message.

    ``reason`` is a short stable label used to count rejections. :mod:`protocol.codec` uses:
    ``"truncated"``, ``"trailing_bytes"``, ``"bad_magic"``, ``"mavlink1"``, ``"bad_flags"``,
    ``"bad_crc"``, ``"unknown_message"``, ``"malformed"``, ``"unsigned"``, ``"bad_signature"``,
    ``"replay"``, ``"wrong_target"``, ``"non_finite"``, ``"out_of_plane"`` and
    ``"unsupported_setpoint"``.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class EncodeError(ProtocolError, ValueError):
    """A domain value that cannot be put on the wire (out of range, non-finite, too long).

    ``reason`` is a short stable label, like :class:`DecodeError`'s.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class TransportError(ProtocolError, ConnectionError):
    """A transport could not be opened or could not send."""


class TransportTimeout(ProtocolError, TimeoutError):
    """Nothing arrived within the timeout. Raised, never returned as None."""


class TransportClosed(TransportError):
    """The transport was used after it was closed."""
