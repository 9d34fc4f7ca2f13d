"""zenoh access control of the deployed topology: the router of docker/zenoh/router.json5 lets
only the guidance identity publish setpoints on ``pdg/*/mavlink/in``.

The router and every client session here use the deployed JSON5 files (loopback copies), so
these tests check the credentials and rules that compose ships. Each party is its own session:
a publisher's own session would deliver to its own subscribers without asking the router.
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
from tests.docker.conftest import LoopbackConfigs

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


@pytest.fixture
def router(loopback_configs: LoopbackConfigs) -> Iterator[zenoh.Session]:
    """The deployed router configuration, as a router-mode session of this process."""
    session = zenoh.open(zenoh.Config.from_file(str(loopback_configs.router)))
    try:
        yield session
    finally:
        session.close()


def client(config: LoopbackConfigs, role: str) -> zenoh.Config:
    path = {"guidance": config.guidance, "vehicle": config.vehicle}[role]
    return zenoh.Config.from_file(str(path))


def anonymous(config: LoopbackConfigs) -> zenoh.Config:
    native = zenoh.Config()
    native.insert_json5("mode", '"client"')
    native.insert_json5("connect/endpoints", json.dumps([config.endpoint]))
    native.insert_json5("scouting/multicast/enabled", "false")
    return native


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
def test_only_guidance_publishes_setpoints(loopback_configs: LoopbackConfigs) -> None:
    setpoints = keys.vehicle_in("x")
    assert setpoints == "pdg/x/mavlink/in"
    with ExitStack() as stack:
        vehicle_x = Party(client(loopback_configs, "vehicle"), stack)
        intruder = Party(client(loopback_configs, "vehicle"), stack)
        guidance = Party(client(loopback_configs, "guidance"), stack)
        vehicle_x.subscribe(setpoints)

        # The guidance's setpoints reach vehicle x.
        guidance_pub, guidance_matched = guidance.publisher(setpoints)
        assert guidance_matched.wait(TIMEOUT_S), "guidance never saw vehicle x subscribe"
        guidance_pub.put(b"setpoint-1")
        assert vehicle_x.next(TIMEOUT_S) == b"setpoint-1"

        # Another session with the vehicle identity cannot: publisher, session put and delete.
        intruder_pub, _ = intruder.publisher(setpoints)
        intruder_pub.put(b"forged-publisher")
        intruder.session.put(setpoints, b"forged-put")
        intruder.session.delete(setpoints)
        time.sleep(NEGATIVE_WAIT_S)  # a dropped frame can only be shown absent after a wait
        guidance_pub.put(b"setpoint-2")  # the path is still up: this one arrives
        assert vehicle_x.next(TIMEOUT_S) == b"setpoint-2"
        time.sleep(NEGATIVE_WAIT_S)
        assert vehicle_x.drain() == []


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
def test_vehicle_state_reaches_guidance_only(loopback_configs: LoopbackConfigs) -> None:
    """The other direction works, and a vehicle identity cannot listen to other vehicles."""
    with ExitStack() as stack:
        vehicle_x = Party(client(loopback_configs, "vehicle"), stack)
        eavesdropper = Party(client(loopback_configs, "vehicle"), stack)
        guidance = Party(client(loopback_configs, "guidance"), stack)
        guidance.subscribe(keys.ALL_VEHICLES_OUT)
        eavesdropper.subscribe(keys.ALL_VEHICLES_OUT)

        state_pub, matched = vehicle_x.publisher(keys.vehicle_out("x"))
        assert matched.wait(TIMEOUT_S), "vehicle x never saw the guidance subscribe"
        state_pub.put(b"state-1")
        assert guidance.next(TIMEOUT_S) == b"state-1"
        time.sleep(NEGATIVE_WAIT_S)
        assert eavesdropper.drain() == []


def _open_and_close(config: zenoh.Config) -> None:
    zenoh.open(config).close()


@pytest.mark.timeout(30)
@pytest.mark.usefixtures("router")
@pytest.mark.parametrize("who", ["anonymous", "wrong-password", "unknown-user"])
def test_unauthenticated_clients_are_refused(loopback_configs: LoopbackConfigs, who: str) -> None:
    if who == "anonymous":
        config = anonymous(loopback_configs)
    else:
        config = client(loopback_configs, "vehicle")
        if who == "wrong-password":
            config.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
        else:
            config.insert_json5("transport/auth/usrpwd/user", '"mallory"')
        config.insert_json5("connect/timeout_ms", "0")  # the deployed 30 s retry: give up at once
    start = time.monotonic()
    with pytest.raises(zenoh.ZError):
        _open_and_close(config)
    assert time.monotonic() - start < 10
