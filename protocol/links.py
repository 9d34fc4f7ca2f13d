"""Building links from command-line choices: zenoh (embedded peer, client, JSON5 file) or UDP."""

from __future__ import annotations

import hmac
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from pdg_errors import ConfigError
from protocol.access_control import fleet_access_control
from protocol.codec import Codec
from protocol.credentials import (
    USERS_FILE,
    VehicleCredentials,
    ZenohLogin,
    load_guidance_credentials,
    load_vehicle_credentials,
)
from protocol.faults import Clock, FaultyTransport, LinkFaults
from protocol.intake_budget import IntakeLimits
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
SHARED_KEY_USER = "pdg"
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
    keystore: Path | None = None
    """The service's ``--keystore``: the ``guidance/`` folder of ``pdg credentials``, one key
    and one zenoh login per vehicle (:mod:`protocol.credentials`); None: one shared key."""
    credentials: Path | None = None
    """A vehicle process's ``--credentials``: the ``vehicles/`` folder of ``pdg credentials``,
    each vehicle's own key, system id and zenoh login; None: one shared key."""
    uplink_faults: LinkFaults | None = None
    """Injected into what each vehicle receives (service to vehicle); ``None``: none."""
    downlink_faults: LinkFaults | None = None
    """Injected into what each vehicle sends (vehicle to service); ``None``: none."""

    def zenoh(
        self, role: Literal["service", "vehicle"], login: ZenohLogin | None = None
    ) -> ZenohConfig:
        """The session of ``role``, with its identity: ``login`` (a vehicle's own), or the
        service's from its keystore, or in the embedded peer default one login derived from
        the shared key. A service that listens itself (peer mode, no config file) admits only
        those logins, and with a keystore enforces each vehicle's access control."""
        if self.zenoh_config is not None:
            config = ZenohConfig.from_file(self.zenoh_config)
        elif self.listen or self.connect or self.zenoh_mode != "peer":
            config = ZenohConfig(mode=self.zenoh_mode, listen=self.listen, connect=self.connect)
        elif role == "service":
            config = ZenohConfig.embedded_service(self.port)
        else:
            config = ZenohConfig.embedded_vehicle(self.port)
        listens = config.config_file is None and config.mode == "peer" and role == "service"
        if role == "service" and self.keystore is not None:
            guidance = load_guidance_credentials(self.keystore)
            config = replace(config, user=guidance.login.user, password=guidance.login.password)
            if listens:
                if guidance.vehicle_logins is None:
                    raise ConfigError(
                        "--keystore",
                        f"no {USERS_FILE}: a service that listens itself needs every vehicle's "
                        "zenoh login",
                        str(self.keystore),
                    )
                acl = fleet_access_control(guidance.keystore)
                config = replace(
                    config, dictionary=guidance.vehicle_logins, access_control=json.dumps(acl)
                )
            return config
        if login is None and config.config_file is None and config.mode == "peer":
            key = None if self.no_signing else configured_key(self.key_file)
            login = None if key is None else shared_key_login(key)
            if listens and login is not None:
                return replace(config, dictionary=(login.dictionary_line,))
        if login is not None:
            config = replace(config, user=login.user, password=login.password)
        return config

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
        return UdpServiceTransport(options.udp_service, IntakeLimits())
    return ZenohServiceTransport(options.zenoh("service"))


def vehicle_transport(
    options: LinkOptions,
    name: str,
    session: object | None = None,
    fleet_inbox: ZenohFleetInbox | None = None,
    login: ZenohLogin | None = None,
) -> ZenohVehicleTransport | UdpVehicleTransport:
    """Vehicle ``name``'s endpoint; over zenoh on ``session`` when given, and fed by
    ``fleet_inbox`` (the process's one subscriber) instead of a subscriber of its own; else on
    a session of its own, with its own ``login`` when it has one."""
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
    return ZenohVehicleTransport(options.zenoh("vehicle", login), name)


def shared_key_login(key: bytes) -> ZenohLogin:
    """The one zenoh login of a fleet that shares ``key``: whoever holds the key may connect."""
    return ZenohLogin(SHARED_KEY_USER, hmac.new(key, b"pdg zenoh login", "sha256").hexdigest())


def service_codec(options: LinkOptions) -> Codec:
    """The service's codec: one key per vehicle with a keystore (``--insecure-no-signing`` is
    refused with one), else the shared key or none."""
    if options.keystore is not None:
        if options.no_signing:
            raise ConfigError("--keystore", "per-vehicle keys sign; drop --insecure-no-signing")
        keystore = load_guidance_credentials(options.keystore).keystore
        return Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, keystore=keystore)
    return Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, options.signing(0))


def vehicle_identity(options: LinkOptions, name: str) -> VehicleCredentials | None:
    """Vehicle ``name``'s own credentials from ``--credentials``; None without."""
    if options.credentials is None:
        return None
    return load_vehicle_credentials(options.credentials, name)


def vehicle_codec(
    options: LinkOptions, system_id: int, identity: VehicleCredentials | None = None
) -> Codec:
    """A vehicle's codec: signed with its own key (``identity``), else the shared one."""
    if identity is not None:
        return Codec(
            identity.key.system_id,
            VEHICLE_COMPONENT_ID,
            Signing(identity.key.key, identity.key.system_id),
        )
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
