"""Guidance survives a flood: garbage from many source ports at the service's UDP port, above
what its decoder can take, neither starves the known vehicles nor slows the service's stop.

The in-process tests drive the guarded endpoint (``protocol.udp_transport``) and its budgets
(``protocol.intake_budget``); the last one runs ``pdg lab flood``'s two phases (real ``pdg
service`` and ``pdg vehicle`` processes, garbage senders) at a small fleet."""

from __future__ import annotations

import contextlib
import socket
import time

import numpy as np
import pytest

from lab.flood import FloodConfig, measure_flood, parse_kernel_drops
from lab.flood_sender import garbage_pool
from protocol.errors import TransportError
from protocol.intake_budget import (
    NOT_MAVLINK2,
    STRANGER_LIMIT,
    STRANGERS_LIMIT,
    IntakeLimits,
    StrangerBudget,
    WindowQuota,
)
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, service_codec, vehicle_codec
from protocol.messages import Heartbeat, VehicleState
from protocol.udp_transport import UdpServiceTransport, UdpVehicleTransport

TIMEOUT_S = 2.0
FLOOD_DATAGRAMS = 20_000
"""Far more than a default socket buffer (about 200 kB) holds."""
STATE = VehicleState(3.0, np.array([100.0, 1400.0]), np.array([90.0, -70.0]), 1900.0, 380.0)


def _flood(target: tuple[str, int], sources: int = 32, datagrams: int = FLOOD_DATAGRAMS) -> None:
    """``datagrams`` of ``pdg lab flood``'s garbage at ``target``, from ``sources`` ports."""
    pool = garbage_pool(seed=1)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(sources)]
    try:
        for i in range(datagrams):
            socks[i % sources].sendto(pool[i % len(pool)], target)
    finally:
        for sock in socks:
            sock.close()


def _states_after_flood(
    intake: IntakeLimits | None, vehicles: int = 1, pause_s: float = 0.0, wait_s: float = 0.3
) -> tuple[list[int], dict[str, int]]:
    """Vehicles of system ids 7, 8, ... are heard (a heartbeat each); ``pause_s`` later (and
    one stranger's datagram read), a flood overfills the shared socket's buffer, and each
    vehicle sends a state: the system ids of the states the service's link takes, in order,
    within ``wait_s`` or until all have come, and its intake's drops."""
    options = LinkOptions(transport="udp")
    with contextlib.ExitStack() as stack:
        endpoint = stack.enter_context(UdpServiceTransport(("127.0.0.1", 0), intake))
        service = MavlinkLink(endpoint, service_codec(options))
        fleet = []
        for system_id in range(7, 7 + vehicles):
            end = stack.enter_context(UdpVehicleTransport(("127.0.0.1", 0), endpoint.local_address))
            fleet.append(MavlinkLink(end, vehicle_codec(options, system_id)))
            fleet[-1].send(Heartbeat(is_guidance=False, active=True))
            assert isinstance(service.recv(TIMEOUT_S).message, Heartbeat)
        if pause_s:
            time.sleep(pause_s)
            _flood(endpoint.local_address, sources=1, datagrams=1)
            service.recv_many(0.1)
        _flood(endpoint.local_address)
        for vehicle in fleet:
            vehicle.send(STATE)
        taken: list[int] = []
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and len(taken) < vehicles:
            batch = service.recv_many(0.1)
            taken += [rx.system_id for rx in batch if isinstance(rx.message, VehicleState)]
        return taken, service.intake_drops


@pytest.mark.timeout(30)
def test_a_known_vehicle_is_heard_first_through_a_flood_that_overfills_the_buffer() -> None:
    taken, drops = _states_after_flood(IntakeLimits(), wait_s=TIMEOUT_S)
    assert taken == [7]
    assert drops[NOT_MAVLINK2] > 0
    assert drops.get(STRANGER_LIMIT, 0) + drops.get(STRANGERS_LIMIT, 0) > 0
    # unguarded, the state meets a full buffer and the kernel drops it
    assert _states_after_flood(None) == ([], {})


@pytest.mark.timeout(30)
def test_own_sockets_are_bounded_and_a_silent_source_is_a_stranger_again() -> None:
    """With one own socket, the second known vehicle shares the flooded buffer and loses its
    state; a vehicle silent for longer than ``known_idle_s`` is a stranger again."""
    assert _states_after_flood(IntakeLimits(own_sockets=1), vehicles=2)[0] == [7]
    assert _states_after_flood(IntakeLimits(known_idle_s=0.05), pause_s=0.2)[0] == []


@pytest.mark.timeout(10)
def test_strangers_reach_the_decoder_only_within_their_budgets() -> None:
    budget = StrangerBudget(IntakeLimits(stranger_per_window=2, strangers_per_window=5))
    assert [budget.admit("a:1", 0.0) for _ in range(3)] == [None, None, STRANGER_LIMIT]
    assert [budget.admit(f"b:{i}", 0.01) for i in range(4)] == [None, None, None, STRANGERS_LIMIT]
    assert budget.admit("a:1", 0.05) == STRANGERS_LIMIT  # the total is spent first
    assert budget.admit("a:1", 0.1) is None  # a new window
    quota = WindowQuota(3, 0.1)
    assert quota.left(0.0) == 3
    quota.take(3)
    assert quota.left(0.09) == 0
    assert quota.window_end_s() == pytest.approx(0.1)
    assert quota.left(0.1) == 3
    with pytest.raises(ValueError, match="window_s"):
        IntakeLimits(window_s=0.0)
    with pytest.raises(ValueError, match="known_per_pass"):
        IntakeLimits(known_per_pass=0)


@pytest.mark.timeout(10)
def test_a_guarded_endpoint_still_refuses_a_port_that_is_taken() -> None:
    with UdpServiceTransport(("127.0.0.1", 0), IntakeLimits()) as first:
        for intake in (IntakeLimits(), None):
            with pytest.raises(TransportError, match="cannot bind"):
                UdpServiceTransport(first.local_address, intake)


@pytest.mark.timeout(10)
def test_kernel_drops_are_read_per_socket_from_proc_net_udp() -> None:
    table = (
        "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  "
        "timeout inode ref pointer drops\n"
        "  1: 0100007F:3A98 00000000:0000 07 00000000:00000000 00:00000000 00000000 0 0 1 2 "
        "0000000000000000 120\n"
        "  2: 0100007F:3A98 0100007F:9C40 01 00000000:00000000 00:00000000 00000000 0 0 2 2 "
        "0000000000000000 3\n"
        "  3: 0100007F:3A99 00000000:0000 07 00000000:00000000 00:00000000 00000000 0 0 3 2 "
        "0000000000000000 99\n"
    )
    assert parse_kernel_drops(table, 0x3A98) == {"shared": 120, "own": 3}


@pytest.mark.timeout(120)
def test_landers_fly_guided_through_a_flood_and_the_service_stops_on_sigterm() -> None:
    """Three landers in realtime at speed 5, a flood at three times the decode capacity from
    64 source ports once they are known; SIGTERM to the service while it goes on."""
    config = FloodConfig(
        ics=(0, 10, 19), speed=5.0, senders=1, sources=64, capacity_window_s=1.0, factor=3.0
    )
    result = measure_flood(config)
    flood = result["flood"]
    assert result["ratio_to_capacity"] > 1.5, result["ratio_to_capacity"]
    for lander in flood["landers"]:
        assert lander["landed"], lander
        assert lander["guided_share"] >= 0.7, lander  # generous: 1.0 on an idle machine
    assert flood["fleet_rc"] == 0
    assert flood["service_rc"] == 0  # it exited by itself (a kill would read -9)
    assert flood["service_errors"] == {}
    drops = flood["intake_drops"]
    assert drops[NOT_MAVLINK2] > 0
    assert drops[STRANGER_LIMIT] > 0
    decoded = sum(flood["decode_rejections"].values())
    sent = sum(r["sent"] for r in flood["senders"])
    assert decoded < 0.2 * sent  # the flood mostly never reached the decoder
    if flood["kernel_drops"] is not None:  # the landers' own sockets lost nothing
        assert flood["kernel_drops"]["own"] == 0
