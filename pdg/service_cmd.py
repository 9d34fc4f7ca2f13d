"""``pdg service``: the long-lived guidance service."""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from pdg.links import LinkOptions, service_codec, service_transport
from protocol.link import MavlinkLink
from service.config import load_service_config
from service.server import GuidanceServer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServiceRunConfig:
    config_path: Path | None = None
    link: LinkOptions = field(default_factory=LinkOptions)
    stats_path: Path | None = None


def install_stop_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``; the loop notices within one poll."""

    def handler(signum: int, frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run(config: ServiceRunConfig, stop: threading.Event | None = None) -> int:
    service_config = load_service_config(config.config_path)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_stop_handlers(stop)
    with service_transport(config.link) as transport:
        server = GuidanceServer(service_config, MavlinkLink(transport, service_codec(config.link)))
        server.serve(stop)
        stats = server.stats()
    text = json.dumps(stats, indent=1)
    if config.stats_path is not None:
        config.stats_path.write_text(text + "\n")
    print(text, file=sys.stderr)
    return 0
