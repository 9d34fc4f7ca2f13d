"""Building links from command-line choices: zenoh (embedded peer, client, JSON5 file) or UDP."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from protocol.codec import Codec
from protocol.signing import Signing, configured_key
from protocol.udp_transport import UdpServiceTransport, UdpVehicleTransport
from protocol.zenoh_transport import (
    DEFAULT_EMBEDDED_PORT,
    ZenohConfig,
    ZenohServiceTransport,
    ZenohVehicleTransport,
)

SERVICE_SYSTEM_ID = 250
SERVICE_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
VEHICLE_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1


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

    def zenoh(self, role: Literal["service", "vehicle"]) -> ZenohConfig:
        if self.zenoh_config is not None:
            return ZenohConfig.from_file(self.zenoh_config)
        if self.listen or self.connect or self.zenoh_mode != "peer":
            return ZenohConfig(mode=self.zenoh_mode, listen=self.listen, connect=self.connect)
        if role == "service":
            return ZenohConfig.embedded_service(self.port)
        return ZenohConfig.embedded_vehicle(self.port)

    def signing(self, link_id: int) -> Signing | None:
        """MAVLink 2 signing when a key is configured (file, or PDG_MAVLINK_KEY)."""
        key = configured_key(self.key_file)
        return None if key is None else Signing(key, link_id)


def service_transport(options: LinkOptions) -> ZenohServiceTransport | UdpServiceTransport:
    if options.transport == "udp":
        return UdpServiceTransport(options.udp_service)
    return ZenohServiceTransport(options.zenoh("service"))


def vehicle_transport(
    options: LinkOptions, name: str, session: object | None = None
) -> ZenohVehicleTransport | UdpVehicleTransport:
    if options.transport == "udp":
        return UdpVehicleTransport(("127.0.0.1", 0), options.udp_service)
    if session is not None:
        return ZenohVehicleTransport(None, name, session=session)  # type: ignore[arg-type]
    return ZenohVehicleTransport(options.zenoh("vehicle"), name)


def service_codec(options: LinkOptions) -> Codec:
    return Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, options.signing(0))


def vehicle_codec(options: LinkOptions, system_id: int) -> Codec:
    return Codec(system_id, VEHICLE_COMPONENT_ID, options.signing(system_id % 256))
