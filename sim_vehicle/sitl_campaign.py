"""A campaign's flights through the real SITL: one ``pdg service`` process, a fleet of vehicles.

:class:`SitlCampaign` starts ``pdg service`` (:class:`service.launcher.ServiceProcess`) serving
the campaign's law, signed with a key made for the run (``mavlink.key`` in the run's folder,
mode 0600), listening on an embedded zenoh peer on a free loopback port. It then flies the
draws in waves: each wave is up to ``wave`` SITL vehicles (:class:`sim_vehicle.runtime.
VehicleRuntime`, lockstep) sharing one zenoh session and one thread
(:func:`sim_vehicle.fleet.fly_fleet`), each with its draw's dispersed vehicle and disturbance,
initial state and noise stream (``flight_rng(seed, i)``), as MAVLink system ``1 + its slot in
the wave``, named ``campaign-s<seed>-d<draw>``. Each announces its dispersed vehicle and flies
the base scenario's ``[truth]`` on top of it, as the in-process flight does. The service
guides every vehicle of the run; a wave starts once the service has let the last wave's system
ids go (its ``SYSTEM_ID_LEASE_S``), so that no vehicle is refused an id another has just held.

What each side sees is what the in-process loop sees (:mod:`sim_vehicle.telemetry`: states
stamped in whole milliseconds with float32 values, float32 commands; the announcement in
doubles), so a draw flown here has, bit for bit, the outcome of the in-process flight; the
campaign checks it draw by draw (:meth:`SitlCampaign.report`). A vehicle's lockstep timeout is
long (:data:`LOCKSTEP_TIMEOUT_S`): a setpoint that comes late must not hand the sample to the
failsafe, which would fly a different descent. A flight that failed, or flew any sample on
anything but a setpoint answering its state, is listed as ``failed``.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from protocol.keyfile import write_key
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, vehicle_codec, vehicle_transport
from protocol.zenoh_transport import ZenohFleetInbox, open_session
from service.launcher import ServiceProcess, free_port
from service.server import SYSTEM_ID_LEASE_S
from sim_vehicle.dispersion import Draw, flight_rng
from sim_vehicle.fleet import fly_fleet
from sim_vehicle.outcome import Outcome
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime, VehicleSummary
from sim_vehicle.scenario import Scenario

LOCKSTEP_TIMEOUT_S = 30.0
"""How long a vehicle waits for the setpoint answering its state before its failsafe flies."""
START_TIMEOUT_S = 60.0
"""How long a vehicle announces itself before it gives up on MISSION_START."""
SERVICE_START_TIMEOUT_S = 60.0
LEASE_MARGIN_S = 0.2
"""Waited beyond the service's system-id lease before a wave reuses the last wave's ids [s]."""
FLIGHT_FIELDS = tuple(Outcome.__dataclass_fields__)
"""The outcome fields a SITL flight and an in-process flight must agree on."""


def vehicle_name(seed: int, index: int) -> str:
    return f"campaign-s{seed}-d{index:06d}"


@dataclass(frozen=True)
class SitlFlight:
    """One draw flown through the SITL."""

    index: int
    summary: VehicleSummary
    wall_s: float

    @property
    def failure(self) -> str | None:
        """Why this flight is not a clean lockstep flight: an error, no outcome, or samples
        flown on anything but a setpoint answering their state; None for a clean one."""
        s = self.summary
        if s.error is not None:
            return str(s.error)
        if s.outcome is None:
            return "no outcome"
        modes = {mode: n for mode, n in s.failsafe_samples.items() if n}
        if set(modes) != {"guided"}:
            return f"failsafe samples {modes}"
        return None


def outcome_fields(outcome: Outcome | None) -> dict[str, Any]:
    """A flight's outcome as a record's fields; without an outcome, nothing scored, not landed."""
    if outcome is not None:
        return outcome.as_dict()
    empty: dict[str, Any] = dict.fromkeys(FLIGHT_FIELDS)
    empty.update(
        landed=False,
        precise=False,
        crashed=False,
        below_floor=False,
        cone_violated=False,
        box_violated=False,
    )
    return empty


def _end_hook(
    index: int, ended: Callable[[int], None]
) -> tuple[Callable[[], None], list[VehicleRuntime]]:
    """An ``after_sample`` hook that calls ``ended(index)`` after the sample that ends the
    descent of the runtime put into the returned list."""
    holder: list[VehicleRuntime] = []

    def after_sample() -> None:
        if holder[0].lander.done:
            ended(index)

    return after_sample, holder


class SitlCampaign:
    """The SITL flights of one campaign (law, seed, base scenario), waves of ``wave``."""

    def __init__(self, law: str, seed: int, scenario: Scenario, wave: int) -> None:
        if not 1 <= wave <= 249:  # system ids 1..249: the service is 250
            raise ValueError(f"wave must be in 1..249, got {wave}")
        self.law, self.seed, self.scenario, self.wave = law, seed, scenario, wave
        self.flights: dict[int, SitlFlight] = {}
        self.waves = 0
        self.wall_s = 0.0
        self.service_stats: dict[str, Any] = {}
        self.service_exit: int | None = None
        self.decode_rejections = 0

    def fly(
        self,
        draws: Sequence[tuple[int, Draw]],
        work_dir: Path,
        took: Callable[[list[SitlFlight]], None] | None = None,
        ended: Callable[[int], None] | None = None,
    ) -> None:
        """Fly ``draws`` ((index, draw) pairs) through a service started in ``work_dir``.

        ``took``, if given, is called with each wave's flights once the whole wave is down;
        ``ended`` with a draw's index as soon as its descent ends (on the fleet's thread)."""
        start = time.perf_counter()
        key_file = work_dir / "mavlink.key"
        key_file.unlink(missing_ok=True)
        write_key(key_file)  # a key for this run alone
        port = free_port()
        options = LinkOptions(port=port, key_file=key_file)
        with contextlib.ExitStack() as stack:
            service = stack.enter_context(
                ServiceProcess(work_dir, port, law=self.law, key_file=key_file)
            )
            service.wait_up(SERVICE_START_TIMEOUT_S)
            session = open_session(options.zenoh("vehicle"))
            with contextlib.closing(session):
                for k in range(0, len(draws), self.wave):
                    if k:  # the last wave's system ids, given up by the service after a lease
                        time.sleep(SYSTEM_ID_LEASE_S + LEASE_MARGIN_S)
                    flown = self._fly_wave(
                        draws[k : k + self.wave], options, session, work_dir, ended
                    )
                    self.waves += 1
                    for flight in flown:
                        self.flights[flight.index] = flight
                    if took is not None:
                        took(flown)
            self.service_exit, _ = service.stop()
            self.service_stats = service.stats()
        self.wall_s = time.perf_counter() - start

    def _fly_wave(
        self,
        wave: Sequence[tuple[int, Draw]],
        options: LinkOptions,
        session: Any,
        work_dir: Path,
        ended: Callable[[int], None] | None,
    ) -> list[SitlFlight]:
        """One wave as one fleet on ``session``; every endpoint closed on return."""
        start = time.perf_counter()
        with contextlib.ExitStack() as stack:
            inbox = stack.enter_context(ZenohFleetInbox(session))
            runtimes = []
            for slot, (index, d) in enumerate(wave):
                system_id = slot + 1
                name = vehicle_name(self.seed, index)
                transport = vehicle_transport(options, name, session, inbox)
                stack.enter_context(transport)
                link = MavlinkLink(transport, vehicle_codec(options, system_id))
                config = VehicleConfig(
                    name=name,
                    system_id=system_id,
                    case_id=0,
                    ic_index=index,
                    seed=self.seed,
                    mode="lockstep",
                    lockstep_timeout_s=LOCKSTEP_TIMEOUT_S,
                    start_timeout_s=START_TIMEOUT_S,
                    out_dir=work_dir,
                )
                scenario = replace(self.scenario, vehicle=d.vehicle, disturbance=d.disturbance)
                hook, holder = (None, []) if ended is None else _end_hook(index, ended)
                runtime = VehicleRuntime(
                    config,
                    scenario,
                    d.initial,
                    link,
                    flight_rng(self.seed, index),
                    after_sample=hook,
                )
                holder.append(runtime)
                runtimes.append(runtime)
            fly_fleet(runtimes, threading.Event(), pump=inbox.pump, pump_wakes=inbox.set_notify)
            summaries = [r.summary() for r in runtimes]
            if ended is not None:  # those that failed before their descent ended
                for r, (index, _) in zip(runtimes, wave, strict=True):
                    if not r.lander.done:
                        ended(index)
        wall = (time.perf_counter() - start) / max(len(wave), 1)
        self.decode_rejections += sum(sum(s.decode_rejections.values()) for s in summaries)
        return [
            SitlFlight(index, summary, wall)
            for (index, _), summary in zip(wave, summaries, strict=True)
        ]

    def report(self, in_process: dict[int, Any]) -> dict[str, Any]:
        """The run's figures, with each draw's outcome compared to its in-process flight
        (``in_process``: draw index to a flight part with an ``outcome`` dict)."""
        failed = sorted(i for i, f in self.flights.items() if f.failure is not None)
        compared = sorted(set(self.flights) & set(in_process))
        differing = [
            i
            for i in compared
            if outcome_fields(self.flights[i].summary.outcome) != in_process[i].outcome
        ]
        stats = self.service_stats
        rejections = sum(sum(v.values()) for v in stats.get("rejections", {}).values())
        return {
            "vehicles": len(self.flights),
            "waves": self.waves,
            "wave": self.wave,
            "wall_s": self.wall_s,
            "compared": len(compared),
            "identical": len(compared) - len(differing),
            "differing": differing,
            "failed": failed,
            "failures": {str(i): self.flights[i].failure for i in failed[:50]},
            "service": {
                "exit": self.service_exit,
                "vehicles": stats.get("vehicles"),
                "setpoints": stats.get("setpoints"),
                "superseded": stats.get("superseded"),
                "state_rejections": rejections,
                "decode_rejections": stats.get("decode_rejections"),
                "errors": stats.get("errors"),
            },
            "vehicle_decode_rejections": self.decode_rejections,
        }
