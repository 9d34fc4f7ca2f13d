"""What the lab's scripted vehicles share: one recorded descent and the mission handshake.

The benchmarks, the capacity search, the transport floor and the fuzzer play vehicles that are
not :class:`~sim_vehicle.runtime.VehicleRuntime`: they replay a recorded descent, so that the
load does not depend on the service's answers. They start their mission as a real vehicle does
(announce until the service's MISSION_START arrives, then accept it).
"""

from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass
from typing import Any

from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink
from protocol.messages import (
    Announcement,
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    VehicleState,
)
from service.announcement import problem_of
from service.guidance import DEFAULT_LAW, make_law
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.closed_loop import fly, ic_rng
from sim_vehicle.scenario import load_scenario


@dataclass(frozen=True)
class RecordedDescent:
    """One descent as the guidance saw it (``observations``) and as the vehicle sent it
    (``states``), with the vehicle's announcement and the problem the service derives."""

    observations: tuple[Observation, ...]
    states: tuple[VehicleState, ...]
    announcement: Announcement
    problem: GuidanceProblem


@functools.lru_cache(maxsize=1)
def recorded_descent() -> RecordedDescent:
    """The default law's descent of the paper's case 1, middle IC, seed 0, one state per
    control sample up to touchdown."""
    scenario = load_scenario()
    case = scenario.case(1)
    index = len(case.initial_states) // 2
    tr = fly(
        make_law(DEFAULT_LAW),
        scenario.vehicle,
        scenario.mission,
        scenario.disturbance,
        case.initial_states[index],
        ic_rng(0, 1, index),
    ).trajectory
    dry = scenario.vehicle.dry_mass_kg
    samples = [
        (float(tr.t_s[k]), tr.r_m[k], tr.v_m_s[k], float(tr.mass_kg[k])) for k in range(len(tr.t_s))
    ]
    announcement = announcement_of(scenario.vehicle, scenario.mission)
    return RecordedDescent(
        observations=tuple(Observation(*s) for s in samples),
        states=tuple(VehicleState(t, r, v, m, m - dry) for t, r, v, m in samples),
        announcement=announcement,
        problem=problem_of(announcement),
    )


def mission_start_ack(message: Any) -> CommandAck | None:
    """The vehicle's answer to the service's MISSION_START; None for any other message."""
    if isinstance(message, CommandRequest) and message.command is Command.MISSION_START:
        return CommandAck(message.command, CommandResult.ACCEPTED)
    return None


def start_mission(link: MavlinkLink, announcement: Announcement, timeout_s: float) -> None:
    """Announce until the service's MISSION_START arrives on ``link``, and accept it; raise
    :class:`TransportTimeout` when none comes within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.send(announcement)
        with contextlib.suppress(TransportTimeout):
            rx = link.recv(0.2)
            ack = mission_start_ack(rx.message)
            if ack is not None:
                link.send(ack, rx.peer, rx.system_id)
                return
    raise TransportTimeout(f"no MISSION_START within {timeout_s} s: is the service up?")
