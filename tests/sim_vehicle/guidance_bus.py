"""A memory bus with a guidance server serving on its own thread, for fleet tests."""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

from protocol.codec import Codec
from protocol.link import MavlinkLink
from protocol.transport import MemoryBus
from service.config import ServiceConfig
from service.server import GuidanceServer


@contextlib.contextmanager
def served_bus(config: ServiceConfig) -> Iterator[MemoryBus]:
    """The bus while the server serves it; the server thread is stopped and joined after."""
    bus, stop = MemoryBus(), threading.Event()
    server = GuidanceServer(config, MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191)))
    serving = threading.Thread(target=server.serve, args=(stop, 0.01), daemon=True)
    serving.start()
    try:
        yield bus
    finally:
        stop.set()
        serving.join(5.0)
    assert not serving.is_alive()
