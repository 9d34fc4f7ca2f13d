"""The SITL vehicle runtime: announces itself, streams state, applies setpoints, fails safe.

Lockstep (like PX4 SITL lockstep): publish state k, wait up to ``lockstep_timeout_s`` for the
setpoint that answers k, apply it, step. Realtime: the sim clock is paced to the wall clock
times ``speed``; each setpoint applies from the sub-step in which it arrives (zero-order hold).
When setpoints go stale the failsafe holds the last one for ``hold_s``, then flies the onboard
fallback law (ZEM/ZEV); both transitions are logged and sent as STATUSTEXT.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from protocol.announcement import announcement_of, problem_of
from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink, Received
from protocol.messages import (
    Command,
    CommandAck,
    CommandRequest,
    CommandResult,
    Heartbeat,
    Setpoint,
    SetpointKind,
    StatusText,
    VehicleState,
)
from service.guidance.problem import Observation
from service.guidance.zemzev import ZemZev
from sim_vehicle.failsafe import FailsafeConfig, Mode, select_mode
from sim_vehicle.lander import Lander
from sim_vehicle.scenario import InitialState, Scenario
from sim_vehicle.telemetry import NavSample

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6


@dataclass(frozen=True)
class VehicleConfig:
    name: str = "lander-1"
    system_id: int = 1
    case_id: int = 1
    ic_index: int = 0
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    speed: float = 1.0
    lockstep_timeout_s: float = 1.0
    start_timeout_s: float = 30.0
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    out_dir: Path = Path("out")

    def __post_init__(self) -> None:
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError("speed must be a positive number")


class GroundHook(Protocol):
    """A ground-tool endpoint (see :mod:`sim_vehicle.ground`), fed once per control sample."""

    def on_sample(self, state: VehicleState, mode: str) -> None: ...

    def poll(self) -> None: ...


@dataclass
class Counters:
    events: Counter[str] = field(default_factory=Counter)
    modes: Counter[str] = field(default_factory=Counter)


class VehicleRuntime:
    """Flies one descent over ``link``. ``run`` returns the JSON summary record."""

    def __init__(
        self,
        config: VehicleConfig,
        scenario: Scenario,
        initial: InitialState,
        link: MavlinkLink,
        rng: np.random.Generator,
        clock: Callable[[], float] = time.monotonic,
        after_sample: Callable[[], None] | None = None,
        ground: GroundHook | None = None,
    ) -> None:
        self._ground = ground
        self.config, self.scenario, self.link = config, scenario, link
        self._after_sample = after_sample
        self.lander = Lander(scenario.vehicle, scenario.mission, scenario.disturbance, initial, rng)
        self.announcement = announcement_of(scenario.vehicle, scenario.mission)
        self._fallback = ZemZev()
        self._problem = problem_of(self.announcement)
        self._clock = clock
        self.counters = Counters()
        self.guidance_peer: str | None = None
        self._latest: Setpoint | None = None
        self._mode = Mode.FALLBACK
        self._started = False
        self._started_descent = False
        self._aborted = False
        self.events: list[dict[str, Any]] = []

    # -- messages --------------------------------------------------------------------------
    def _event(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        t = self.lander.state.t_s
        log.info("%s t=%.1f s: %s", self.config.name, t, text)
        self.events.append({"t_s": t, "event": text})
        self.link.send(StatusText(severity, text), self.guidance_peer)

    def _announce(self) -> None:
        self.link.send(Heartbeat(is_guidance=False, active=self._started), self.guidance_peer)
        self.link.send(self.announcement, self.guidance_peer)

    def _handle(self, rx: Received) -> None:
        msg = rx.message
        if isinstance(msg, Setpoint):
            self._on_setpoint(msg)
        elif isinstance(msg, CommandRequest):
            self._on_command(rx, msg)
        elif isinstance(msg, Heartbeat):
            pass
        else:
            self.counters.events["ignored_" + type(msg).__name__] += 1

    def _on_command(self, rx: Received, msg: CommandRequest) -> None:
        if msg.target_system not in (0, self.config.system_id):
            self.counters.events["command_for_other_system"] += 1
            return
        if msg.command is Command.MISSION_START:
            self.guidance_peer = rx.peer
            result = CommandResult.ACCEPTED
            if not self._started:
                self._started = True
        elif msg.command is Command.ABORT:
            self._aborted = True
            result = CommandResult.ACCEPTED
        elif msg.command is Command.REQUEST_ANNOUNCEMENT:
            self.link.send(self.announcement, rx.peer)
            result = CommandResult.ACCEPTED
        else:
            result = CommandResult.UNSUPPORTED
        self.link.send(CommandAck(msg.command, result), rx.peer, target_system=rx.system_id)

    def _on_setpoint(self, sp: Setpoint) -> None:
        now = self.lander.state.t_s
        if sp.time_s > now + 1e-9:
            self.counters.events["setpoint_from_future"] += 1
            return
        if self._latest is not None and sp.time_s <= self._latest.time_s:
            self.counters.events["setpoint_stale_or_duplicate"] += 1
            return
        self._latest = sp

    # -- control ---------------------------------------------------------------------------
    def _force_of(self, sp: Setpoint, sample: NavSample) -> np.ndarray:
        if sp.kind is SetpointKind.ACCELERATION:
            return np.asarray(sp.value, dtype=float) * sample.mass_kg
        return np.asarray(sp.value, dtype=float)

    def _fallback_force(self, sample: NavSample) -> np.ndarray:
        obs = Observation(sample.time_s, sample.r_m, sample.v_m_s, sample.mass_kg)
        _, force, _ = self._fallback.step(
            self._fallback.reset(self._problem, obs), obs, self._problem
        )
        return force

    def _command(self, sample: NavSample) -> np.ndarray:
        latest = None if self._latest is None else self._latest.time_s
        mode = select_mode(sample.time_s, latest, self.config.failsafe, self.scenario.mission.dt_s)
        if mode is not self._mode and self._started_descent:
            if mode is Mode.HOLD:
                self._event("setpoints stale: holding the last setpoint", MAV_SEVERITY_WARNING)
            elif mode is Mode.FALLBACK:
                self._event("setpoint loss: onboard fallback law engaged", MAV_SEVERITY_WARNING)
            else:
                self._event("guidance setpoints restored")
        self._mode = mode
        self.counters.modes[mode.value] += 1
        if mode is Mode.FALLBACK or self._latest is None:
            return self._fallback_force(sample)
        return self._force_of(self._latest, sample)

    def _publish_state(self) -> NavSample:
        sample = self.lander.report()
        state = VehicleState(
            sample.time_s, sample.r_m, sample.v_m_s, sample.mass_kg, sample.propellant_kg
        )
        self.link.send(state, self.guidance_peer)
        if self._ground is not None:
            self._ground.on_sample(state, self._mode.value)
        return sample

    def _answers(self, sample: NavSample) -> Callable[[], bool]:
        """True once the setpoint answering ``sample`` has arrived."""
        return lambda: self._latest is not None and self._latest.time_s >= sample.time_s

    def _drain(self, until: float, answered: Callable[[], bool]) -> None:
        """Handle incoming messages until ``until`` (monotonic) or ``answered()`` holds.

        Whatever is already queued is always handled, even when the deadline has passed, so a
        vehicle running behind the wall clock still sees its setpoints.
        """
        while not answered():
            remaining = max(until - self._clock(), 0.0)
            try:
                self._handle(self.link.recv(remaining))
            except TransportTimeout:
                return

    # -- phases ----------------------------------------------------------------------------
    def _wait_for_start(self, stop: threading.Event) -> None:
        deadline = self._clock() + self.config.start_timeout_s
        while not self._started:
            if stop.is_set():
                raise RuntimeError("stopped before the mission started")
            if self._clock() > deadline:
                raise TimeoutError(
                    f"no MISSION_START within {self.config.start_timeout_s} s: is the service up?"
                )
            self._announce()
            if self._ground is not None:
                self._ground.poll()
            self._drain(min(self._clock() + 1.0, deadline), lambda: self._started)

    def _descend(self, stop: threading.Event) -> None:
        cfg = self.config
        self._started_descent = True
        self._event("descent started")
        wall0 = self._clock()
        last_beat = -math.inf
        while not self.lander.done and not stop.is_set() and not self._aborted:
            if self._clock() - last_beat >= 1.0:
                self.link.send(Heartbeat(is_guidance=False, active=True), self.guidance_peer)
                last_beat = self._clock()
            sample = self._publish_state()
            if cfg.mode == "lockstep":
                self._drain(self._clock() + cfg.lockstep_timeout_s, self._answers(sample))
                self.lander.step(self._command(sample))
            else:
                self.lander.step(self._realtime_forces(sample, wall0))
            if self._after_sample is not None:
                self._after_sample()
        if self._aborted:
            self._event("mission aborted by command", MAV_SEVERITY_WARNING)

    def _realtime_forces(self, sample: NavSample, wall0: float) -> np.ndarray:
        """Forces per sub-step over one sample: each setpoint applies from the sub-step in
        which it arrived (zero-order hold), the one before it until then."""
        n = self.scenario.mission.substeps
        step_wall = self.scenario.mission.dt_s / self.config.speed
        start = wall0 + self.lander.step_index * step_wall
        end = start + step_wall
        rows = np.empty((n, 2))
        rows[:] = self._command(sample)
        while True:
            remaining = max(end - self._clock(), 0.0)
            try:
                rx = self.link.recv(remaining)
            except TransportTimeout:
                return rows
            before = self._latest
            self._handle(rx)
            if self._latest is not before:
                first = math.ceil((self._clock() - start) / (step_wall / n))
                if first < n:
                    rows[max(first, 0) :] = self._command(sample)

    def run(self, stop: threading.Event | None = None) -> dict[str, Any]:
        stop = stop or threading.Event()
        error: str | None = None
        try:
            self._wait_for_start(stop)
            self._descend(stop)
        except Exception as err:  # the summary must still be written
            error = f"{type(err).__name__}: {err}"
            log.error("%s failed: %s", self.config.name, error)
        return self.summary(error)

    def summary(self, error: str | None) -> dict[str, Any]:
        cfg = self.config
        record: dict[str, Any] = {
            "vehicle": cfg.name,
            "case": cfg.case_id,
            "ic": cfg.ic_index,
            "seed": cfg.seed,
            "mode": cfg.mode,
            "error": error,
            "events": self.events,
            "failsafe_samples": dict(self.counters.modes),
            "counters": dict(self.counters.events),
            "decode_rejections": dict(self.link.rejections),
        }
        if self.lander.step_index > 0:
            record.update(self.lander.outcome().as_dict())
        return record


def write_summary(record: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1) + "\n")
