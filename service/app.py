"""``pdg service``: the long-lived guidance service, as one entry that takes its config and a
stop event."""

from __future__ import annotations

import functools
import json
import logging
import os
import signal
import threading
from collections.abc import Callable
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
    """Where the counters are written as JSON, every second while it runs and on exit (each
    time whole: a temporary file renamed over it); None: nowhere."""


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop``; a loop that watches it notices within one poll."""

    def handler(signum: int, frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def serve(
    config: ServiceConfig,
    link: LinkOptions,
    stop: threading.Event,
    report: Callable[[ServiceStats], None] | None = None,
) -> ServiceStats:
    """Guide every vehicle heard on ``link`` until ``stop`` is set, handing the counters to
    ``report`` every second meanwhile; the transport is opened and closed here."""
    with service_transport(link) as transport:
        server = GuidanceServer(config, MavlinkLink(transport, service_codec(link)))
        server.serve(stop, report=report)
        return server.stats()


def write_stats(path: Path, stats: ServiceStats) -> None:
    """``stats`` as JSON at ``path``, replacing it whole: a reader never sees half a file."""
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(json.dumps(stats.as_dict(), indent=1) + "\n")
    os.replace(partial, path)


def run(config: ServiceRunConfig, stop: threading.Event) -> ServiceStats:
    """Load the config (a bad one is refused before anything opens), serve, write the stats."""
    service_config = load_service_config(config.config_path)
    if config.stats_path is not None and not config.stats_path.parent.is_dir():
        raise ConfigError("--stats", f"folder {config.stats_path.parent} does not exist")
    path = config.stats_path
    report = None if path is None else functools.partial(write_stats, path)
    stats = serve(service_config, config.link, stop, report)
    if path is not None:
        write_stats(path, stats)
    return stats
