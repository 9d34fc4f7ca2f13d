"""``pdg service``: the long-lived guidance service, as one entry that takes its config and a
stop event."""

from __future__ import annotations

import json
import logging
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from pdg_errors import ConfigError
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, service_codec, service_transport
from service.config import ServiceConfig, load_service_config
from service.server import GuidanceServer, ServiceStats

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServiceRunConfig:
    config_path: Path | None = None
    """The service TOML (:mod:`service.config`); None: the defaults."""
    link: LinkOptions = field(default_factory=LinkOptions)
    stats_path: Path | None = None
    """Where the counters are written as JSON on exit; None: nowhere."""


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``; a loop that watches it notices within one poll."""

    def handler(signum: int, frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def serve(config: ServiceConfig, link: LinkOptions, stop: threading.Event) -> ServiceStats:
    """Guide every vehicle heard on ``link`` until ``stop`` is set; the transport is opened and
    closed here."""
    with service_transport(link) as transport:
        server = GuidanceServer(config, MavlinkLink(transport, service_codec(link)))
        server.serve(stop)
        return server.stats()


def run(config: ServiceRunConfig, stop: threading.Event) -> ServiceStats:
    """Load the config (a bad one is refused before anything opens), serve, write the stats."""
    service_config = load_service_config(config.config_path)
    if config.stats_path is not None and not config.stats_path.parent.is_dir():
        raise ConfigError("--stats", f"folder {config.stats_path.parent} does not exist")
    stats = serve(service_config, config.link, stop)
    if config.stats_path is not None:
        config.stats_path.write_text(json.dumps(stats.as_dict(), indent=1) + "\n")
    return stats
