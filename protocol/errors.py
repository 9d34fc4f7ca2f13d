"""Protocol-layer errors, part of the project's one exception tree (:mod:`pdg.errors`)."""

from pdg.errors import PdgError


class ProtocolError(PdgError):
    """Base of protocol-layer errors."""


class DecodeError(ProtocolError, ValueError):
    """A frame that cannot be decoded: bad bytes, bad CRC, bad signature, unknown message.

    ``reason`` is a short stable label used to count rejections (e.g. ``"crc"``, ``"signature"``).
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class TransportTimeout(ProtocolError, TimeoutError):
    """Nothing arrived within the timeout. Raised, never returned as None."""


class TransportClosed(ProtocolError, ConnectionError):
    """The transport was used after it was closed."""
