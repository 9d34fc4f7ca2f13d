"""zenoh access control of the deployed topology: the router configuration that ``pdg
credentials`` writes lets each vehicle identity put only on its own ``pdg/<name>/mavlink/out``
and hear only its own ``pdg/<name>/mavlink/in``, lets the guidance identity hear every ``out``
and put on every ``in``, and admits no client without valid credentials.

The router is that generated file (a loopback copy); every client is a docker/zenoh/*.json5
file (a loopback copy) with the login the service and the vehicles insert from their
credentials, through the same ``LinkOptions.zenoh``. Each party is its own session: a
publisher's own session would deliver to its own subscribers without asking the router.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from typing import Any

import pytest
import zenoh

from protocol import keys
from protocol.links import LinkOptions, vehicle_identity
from tests.docker.conftest import LoopbackDeployment

A, B = "lander-c2-00", "lander-c2-01"
"""Two vehicles of the fleet that compose flies."""

NEGATIVE_WAIT_S = 0.5
"""How long a frame that the router must drop is given to show up anyway."""
TIMEOUT_S = 5.0


class Party:
    """A zenoh client session; callbacks only enqueue (no blocking, no zenoh calls)."""

    def __init__(self, config: zenoh.Config, stack: ExitStack) -> None:
        self.session = zenoh.open(config)
        stack.callback(self.session.close)
        self.received: queue.Queue[bytes] = queue.Queue()

    def subscribe(self, key: str) -> None:
        self.session.declare_subscriber(key, lambda s: self.received.put(s.payload.to_bytes()))

    def publisher(self, key: str) -> tuple[Any, threading.Event]:
        """A publisher and an event set while it has a matching subscriber."""
        publisher = self.session.declare_publisher(key)
        matched = threading.Event()

        def on_status(status: Any) -> None:
            if status.matching:
                matched.set()
            else:
                matched.clear()

        publisher.declare_matching_listener(on_status)
        # A MatchingStatus object (always truthy; zenoh's stub says bool): read .matching.
        status: Any = publisher.matching_status
        if status.matching:
            matched.set()
        return publisher, matched

    def next(self, timeout_s: float) -> bytes | None:
        try:
            return self.received.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def drain(self) -> list[bytes]:
        frames = []
        while (frame := self.next(0)) is not None:
            frames.append(frame)
        return frames


@pytest.fixture(scope="module")
def router(deployment: LoopbackDeployment) -> Iterator[zenoh.Session]:
    """The generated router configuration, as a router-mode session of this process."""
    session = zenoh.open(zenoh.Config.from_file(str(deployment.router)))
    try:
        yield session
    finally:
        session.close()


def vehicle(deployment: LoopbackDeployment, name: str) -> zenoh.Config:
    """What ``pdg vehicle --credentials`` opens for vehicle ``name``."""
    options = LinkOptions(
        zenoh_config=deployment.vehicle, credentials=deployment.credentials / "vehicles"
    )
    identity = vehicle_identity(options, name)
    assert identity is not None
    return options.zenoh("vehicle", identity.login).to_zenoh()


def guidance(deployment: LoopbackDeployment) -> zenoh.Config:
    """What ``pdg service --keystore`` opens."""
    options = LinkOptions(
        zenoh_config=deployment.guidance, keystore=deployment.credentials / "guidance"
    )
    return options.zenoh("service").to_zenoh()


def assert_only(party: Party, expected: list[bytes]) -> None:
    """``party`` gets ``expected`` and, given time for anything else to arrive, nothing more."""
    got = [frame for _ in expected if (frame := party.next(TIMEOUT_S)) is not None]
    time.sleep(NEGATIVE_WAIT_S)  # a dropped frame can only be shown absent after a wait
    assert sorted(got + party.drain()) == sorted(expected)


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
def test_a_vehicle_puts_state_only_on_its_own_key(deployment: LoopbackDeployment) -> None:
    """The guidance hears every vehicle's state; a vehicle cannot put state under another's
    name, by publisher or by session put or delete."""
    with ExitStack() as stack:
        a = Party(vehicle(deployment, A), stack)
        b = Party(vehicle(deployment, B), stack)
        ground = Party(guidance(deployment), stack)
        ground.subscribe(keys.ALL_VEHICLES_OUT)
        a_state, a_matched = a.publisher(keys.vehicle_out(A))
        b_state, b_matched = b.publisher(keys.vehicle_out(B))
        assert a_matched.wait(TIMEOUT_S), "vehicle A never saw the guidance subscribe"
        assert b_matched.wait(TIMEOUT_S), "vehicle B never saw the guidance subscribe"

        forged, _ = a.publisher(keys.vehicle_out(B))
        forged.put(b"forged-b-state-publisher")
        a.session.put(keys.vehicle_out(B), b"forged-b-state-put")
        a.session.delete(keys.vehicle_out(B))
        a_state.put(b"a-state")
        b_state.put(b"b-state")
        assert_only(ground, [b"a-state", b"b-state"])


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
def test_a_vehicle_hears_only_its_own_setpoints(deployment: LoopbackDeployment) -> None:
    """The guidance puts on every vehicle's input; a vehicle hears its own and neither another
    vehicle's input nor any vehicle's state."""
    with ExitStack() as stack:
        a = Party(vehicle(deployment, A), stack)
        b = Party(vehicle(deployment, B), stack)
        # B's identity in a session of its own (its own samples reach every matching subscriber
        # of a session): it subscribes to A's setpoints, every setpoint and every state.
        eavesdropper = Party(vehicle(deployment, B), stack)
        ground = Party(guidance(deployment), stack)
        a.subscribe(keys.vehicle_in(A))
        b.subscribe(keys.vehicle_in(B))
        for key in (keys.vehicle_in(A), keys.ALL_VEHICLES_IN, keys.ALL_VEHICLES_OUT):
            eavesdropper.subscribe(key)
        to_a, a_matched = ground.publisher(keys.vehicle_in(A))
        to_b, b_matched = ground.publisher(keys.vehicle_in(B))
        assert a_matched.wait(TIMEOUT_S), "guidance never saw vehicle A subscribe"
        assert b_matched.wait(TIMEOUT_S), "guidance never saw vehicle B subscribe"

        to_a.put(b"setpoint-a")
        to_b.put(b"setpoint-b")
        a.session.put(keys.vehicle_out(A), b"a-state")
        assert_only(a, [b"setpoint-a"])
        assert_only(b, [b"setpoint-b"])
        assert eavesdropper.drain() == []


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
def test_no_vehicle_puts_setpoints(deployment: LoopbackDeployment) -> None:
    """A vehicle identity can put on no ``in`` key: neither another vehicle's nor its own."""
    with ExitStack() as stack:
        attacker = Party(vehicle(deployment, A), stack)
        a = Party(vehicle(deployment, A), stack)  # A itself, in a session of its own
        b = Party(vehicle(deployment, B), stack)
        ground = Party(guidance(deployment), stack)
        a.subscribe(keys.vehicle_in(A))
        b.subscribe(keys.vehicle_in(B))
        to_a, a_matched = ground.publisher(keys.vehicle_in(A))
        to_b, b_matched = ground.publisher(keys.vehicle_in(B))
        assert a_matched.wait(TIMEOUT_S), "guidance never saw vehicle A subscribe"
        assert b_matched.wait(TIMEOUT_S), "guidance never saw vehicle B subscribe"

        for key in (keys.vehicle_in(A), keys.vehicle_in(B)):
            forged, _ = attacker.publisher(key)
            forged.put(b"forged-publisher")
            attacker.session.put(key, b"forged-put")
            attacker.session.delete(key)
        to_a.put(b"setpoint-a")  # the path is up: the guidance's setpoints still arrive
        to_b.put(b"setpoint-b")
        assert_only(a, [b"setpoint-a"])
        assert_only(b, [b"setpoint-b"])


def _anonymous(deployment: LoopbackDeployment) -> zenoh.Config:
    native = zenoh.Config()
    native.insert_json5("mode", '"client"')
    native.insert_json5("connect/endpoints", json.dumps([deployment.endpoint]))
    native.insert_json5("scouting/multicast/enabled", "false")
    return native


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
@pytest.mark.parametrize(
    "who", ["anonymous", "another-vehicles-password", "unknown-user", "guidance-without-keystore"]
)
def test_unauthenticated_clients_are_refused(deployment: LoopbackDeployment, who: str) -> None:
    if who == "anonymous":
        config = _anonymous(deployment)
    elif who == "guidance-without-keystore":
        config = zenoh.Config.from_file(str(deployment.guidance))
    else:
        config = vehicle(deployment, A)
        if who == "another-vehicles-password":
            password = deployment.vehicle_login(B).password
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        else:
            config.insert_json5("transport/auth/usrpwd/user", '"mallory"')
    config.insert_json5("connect/timeout_ms", "0")  # the deployed 30 s retry: give up at once
    with pytest.raises(zenoh.ZError):
        zenoh.open(config).close()
