"""Building links from command-line choices: zenoh (embedded peer, client, JSON5 file) or UDP."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pdg_errors import ConfigError
from protocol.codec import Codec
from protocol.faults import Clock, FaultyTransport, LinkFaults
from protocol.signing import Signing, configured_key
from protocol.transport import Transport
from protocol.udp_transport import UdpServiceTransport, UdpVehicleTransport
from protocol.zenoh_transport import (
    DEFAULT_EMBEDDED_PORT,
    ZenohConfig,
    ZenohFleetInbox,
    ZenohServiceTransport,
    ZenohVehicleTransport,
)

SERVICE_SYSTEM_ID = 250
SERVICE_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
VEHICLE_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
MISSING_KEY_HELP = (
    "MAVLink 2 signing is on and no key is configured: run `pdg keygen FILE` and pass "
    "--key-file FILE or set PDG_MAVLINK_KEY to its contents (--insecure-no-signing runs unsigned)"
)


@dataclass(frozen=True)
class LinkOptions:
    """Where the MAVLink frames go. Defaults: zenoh peer mode on loopback, no router."""

    transport: Literal["zenoh", "udp"] = "zenoh"
    zenoh_config: Path | None = None
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    port: int = DEFAULT_EMBEDDED_PORT
    udp_service: tuple[str, int] = ("127.0.0.1", 14600)
    key_file: Path | None = None
    no_signing: bool = False
    """``--insecure-no-signing``: send unsigned and believe every frame; else a key is required."""
    uplink_faults: LinkFaults | None = None
    """Injected into what each vehicle receives (service to vehicle); ``None``: none."""
    downlink_faults: LinkFaults | None = None
    """Injected into what each vehicle sends (vehicle to service); ``None``: none."""

    def zenoh(self, role: Literal["service", "vehicle"]) -> ZenohConfig:
        if self.zenoh_config is not None:
            return ZenohConfig.from_file(self.zenoh_config)
        if self.listen or self.connect or self.zenoh_mode != "peer":
            return ZenohConfig(mode=self.zenoh_mode, listen=self.listen, connect=self.connect)
        if role == "service":
            return ZenohConfig.embedded_service(self.port)
        return ZenohConfig.embedded_vehicle(self.port)

    def key(self) -> bytes | None:
        """The signing key, from ``key_file`` or else $PDG_MAVLINK_KEY; None only with
        ``no_signing``. No key configured is a :class:`ConfigError` ``signing_key``."""
        if self.no_signing:
            return None
        key = configured_key(self.key_file)
        if key is None:
            raise ConfigError("signing_key", MISSING_KEY_HELP)
        return key

    def signing(self, link_id: int) -> Signing | None:
        """Signing with :meth:`key` as this end's ``link_id``; None with ``no_signing``."""
        key = self.key()
        return None if key is None else Signing(key, link_id)


def service_transport(options: LinkOptions) -> ZenohServiceTransport | UdpServiceTransport:
    if options.transport == "udp":
        return UdpServiceTransport(options.udp_service)
    return ZenohServiceTransport(options.zenoh("service"))


def vehicle_transport(
    options: LinkOptions,
    name: str,
    session: object | None = None,
    fleet_inbox: ZenohFleetInbox | None = None,
) -> ZenohVehicleTransport | UdpVehicleTransport:
    """Vehicle ``name``'s endpoint; over zenoh on ``session`` when given, and fed by
    ``fleet_inbox`` (the process's one subscriber) instead of a subscriber of its own."""
    if options.transport == "udp":
        return UdpVehicleTransport(("127.0.0.1", 0), options.udp_service)
    if session is not None:
        transport = ZenohVehicleTransport(
            None,
            name,
            session=session,  # type: ignore[arg-type]
            subscribe=fleet_inbox is None,
        )
        if fleet_inbox is not None:
            fleet_inbox.register(transport)
        return transport
    return ZenohVehicleTransport(options.zenoh("vehicle"), name)


def service_codec(options: LinkOptions) -> Codec:
    return Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, options.signing(0))


def vehicle_codec(options: LinkOptions, system_id: int) -> Codec:
    return Codec(system_id, VEHICLE_COMPONENT_ID, options.signing(system_id % 256))


def with_link_faults(
    options: LinkOptions,
    transport: Transport,
    rng: np.random.Generator,
    clock: Clock | None = None,
) -> Transport:
    """``transport`` (a vehicle's) wrapped in a :class:`FaultyTransport` that applies
    ``downlink_faults`` to what it sends and ``uplink_faults`` to what it receives; unchanged
    when neither is set. Closing the wrapper closes ``transport``.

    ``clock`` times delays, and outages until the owner sets an outage clock
    (:meth:`FaultyTransport.set_outage_clock`; ``pdg vehicle`` sets the descent's sim clock);
    by default wall seconds since this call.
    """
    if options.uplink_faults is None and options.downlink_faults is None:
        return transport
    if clock is None:
        t0_s = time.monotonic()

        def clock() -> float:
            return time.monotonic() - t0_s

    return FaultyTransport(transport, options.downlink_faults, options.uplink_faults, rng, clock)


def link_fault_summary(transport: Transport) -> dict[str, dict[str, int]] | None:
    """The fault counters of a :func:`with_link_faults` transport for a vehicle's summary, as
    ``{"downlink": ..., "uplink": ...}``; ``None`` for a plain transport."""
    if not isinstance(transport, FaultyTransport):
        return None
    counts = transport.counters.as_dict()
    return {"downlink": counts["send"], "uplink": counts["recv"]}
