"""The SITL vehicle runtime: announces itself, streams state, applies setpoints, fails safe.

Lockstep (like PX4 SITL lockstep): publish state k, wait up to ``lockstep_timeout_s`` for the
setpoint that answers k, apply it, step. Realtime: the sim clock is paced to the wall clock
times ``speed``; each setpoint applies from the sub-step in which it arrives (zero-order hold).
When setpoints go stale the failsafe holds the last one for ``hold_s``, then flies the onboard
fallback law (ZEM/ZEV behind the glide-slope filter); both transitions are logged and sent as
STATUSTEXT, and so are frames its link refuses (rate-limited, with their count by reason).

The runtime is event driven (``start``, ``on_message``, ``on_timer``, ``next_deadline``), so
one thread can fly a whole fleet (:mod:`sim_vehicle.fleet`); ``run`` is the loop for one. A
fleet can also take over the physics (:meth:`VehicleRuntime.defer_steps`): the runtime then
hands each sample it would fly to the fleet's batch, and the fleet flies the whole batch at once
(:func:`sim_vehicle.lander.step_many`) before each runtime carries on (:meth:`complete_step`).

The vehicle announces its scenario's ``[vehicle]`` and its onboard laws are told the same;
its lander flies the scenario's ``[truth]`` on top of it where one is given.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink, Received, Rejection
from protocol.links import SERVICE_SYSTEM_ID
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
from protocol.rate_limit import RateLimitedCounts
from service.announcement import problem_of
from service.guidance.problem import Observation
from sim_vehicle.announcement import announcement_of
from sim_vehicle.failsafe import FailsafeConfig, Mode, select_mode
from sim_vehicle.ground import GroundSample
from sim_vehicle.ground_view import FAILSAFE_MODES, FlightMode
from sim_vehicle.lander import Lander
from sim_vehicle.onboard_guard import OnboardGuard
from sim_vehicle.outcome import Outcome
from sim_vehicle.scenario import InitialState, Scenario
from sim_vehicle.telemetry import NavSample, received_command

log = logging.getLogger(__name__)

STOP_POLL_S = 0.1
"""The single-vehicle loop looks at its stop event at least this often [s]."""
REJECTION_REPORT_S = 1.0
"""At most one event per reason of refused frames in this time [s]."""

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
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
    start_phase_s: float = 0.0
    """Realtime: wall seconds between MISSION_START and the first state (a fleet spreads its
    vehicles' sample phases so that their states do not reach the service in one burst)."""
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    out_dir: Path = Path("out")

    def __post_init__(self) -> None:
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError("speed must be a positive number")


@dataclass(frozen=True)
class FlightError:
    """Why a flight ended without flying its descent to the end. ``reason`` is a stable label
    (``no_mission_start``, ``stopped_before_start``, or the exception's class name for a
    failure inside the loop; ``key_mismatch`` when, with no MISSION_START, frames from the
    service's system failed the signature check; ``refused`` when, with none, the service said
    why in a STATUSTEXT, e.g. ``system_id_in_use``); ``message`` says what happened."""

    reason: str
    message: str

    def __str__(self) -> str:
        return f"{self.reason}: {self.message}"


@dataclass(frozen=True)
class VehicleSummary:
    """What one vehicle's flight did: its identity, why it failed (if it did), its events and
    counters, and its scored outcome (None before its first control sample)."""

    vehicle: str
    case: int
    ic: int
    seed: int
    mode: str
    error: FlightError | None
    events: tuple[dict[str, Any], ...]
    failsafe_samples: dict[str, int]
    counters: dict[str, int]
    onboard_guard_interventions: int
    decode_rejections: dict[str, int]
    outcome: Outcome | None

    @property
    def landed(self) -> bool:
        """Flew to the end and landed (the full definition, :mod:`sim_vehicle.outcome`)."""
        return self.error is None and self.outcome is not None and self.outcome.landed

    def as_dict(self) -> dict[str, Any]:
        """The JSON record: the fields, with the outcome's merged in."""
        record: dict[str, Any] = {
            "vehicle": self.vehicle,
            "case": self.case,
            "ic": self.ic,
            "seed": self.seed,
            "mode": self.mode,
            "error": None if self.error is None else asdict(self.error),
            "events": list(self.events),
            "failsafe_samples": self.failsafe_samples,
            "counters": self.counters,
            "onboard_guard_interventions": self.onboard_guard_interventions,
            "decode_rejections": self.decode_rejections,
        }
        if self.outcome is not None:
            record.update(self.outcome.as_dict())
        return record


class Phase(Enum):
    WAITING = "waiting"  # announcing, until MISSION_START
    DESCENDING = "descending"
    DONE = "done"


class GroundHook(Protocol):
    """A ground-tool endpoint (:class:`sim_vehicle.ground.GroundStation`): told each state,
    each flown mode, and each event."""

    def on_sample(self, sample: GroundSample) -> None: ...

    def set_mode(self, mode: FlightMode, *, on_ground: bool | None = None) -> None: ...

    def status_text(self, severity: int, text: str) -> None: ...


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
        self.lander = Lander(
            scenario.vehicle, scenario.mission, scenario.disturbance, initial, rng, scenario.truth
        )
        self.announcement = announcement_of(scenario.vehicle, scenario.mission)
        self._fallback = config.failsafe.fallback.law()
        self._fallback_state: Any = None
        self._fallback_cache: tuple[int, np.ndarray] | None = None
        self._problem = problem_of(self.announcement)
        self._guard = OnboardGuard(self._problem, config.failsafe.fallback.cone)
        box = 10.0 * np.array([self._problem.fx_max_n, self._problem.fz_max_n])
        self._setpoint_limits = {  # beyond these no setpoint is taken (accept_setpoint)
            SetpointKind.FORCE: box.tolist(),
            SetpointKind.ACCELERATION: (box / self._problem.dry_mass_kg).tolist(),
        }
        self._clock = clock
        self._rejections: RateLimitedCounts[str] = RateLimitedCounts(REJECTION_REPORT_S, clock)
        self._service_signature_failures = 0
        self._service_said: str | None = None
        """The last STATUSTEXT from the service's system: why it refused, when it did."""
        """Frames from the service's system id that failed the signature check."""
        link.on_reject = self._on_frame_rejected
        self.counters = Counters()
        self.guidance_peer: str | None = None
        self._guidance_system: int | None = None  # whose MISSION_START this vehicle accepted
        self._latest: Setpoint | None = None
        self._mode = Mode.FALLBACK
        self._started = False
        self._aborted = False
        self.events: list[dict[str, Any]] = []
        self.error: FlightError | None = None
        self._phase = Phase.WAITING
        self._timer = math.inf
        self._start_deadline = math.inf
        self._last_beat = -math.inf
        self._wall0 = 0.0
        self._sample: NavSample | None = None
        self._sample_start = 0.0
        self._rows = np.zeros((scenario.mission.substeps, 2))
        self._flown: tuple[tuple[float, float], tuple[float, float]] | None = None
        """The thrust commanded and applied over the last flown sample (ground telemetry)."""
        self._batch: list[VehicleRuntime] | None = None
        self.pending_force: np.ndarray | None = None
        """The force of the sample handed to the fleet's batch, until it is flown."""

    # -- messages --------------------------------------------------------------------------
    def _event(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        """An event of this vehicle: a line of its log (INFO: per-vehicle lines go to the log
        file, not the terminal), its summary's ``events``, and a STATUSTEXT of ``severity`` to
        the service and the ground link."""
        t = self.lander.state.t_s
        log.info("%s t=%.1f s: %s", self.config.name, t, text)
        self.events.append({"t_s": t, "event": text})
        self.link.send(StatusText(severity, text), self.guidance_peer)
        if self._ground is not None:
            self._ground.status_text(severity, text)

    def _on_frame_rejected(self, rejection: Rejection) -> None:
        """A frame the link refused: reported as an event (rate-limited per reason), and, when
        it claims the service's system and fails the signature check, counted for the
        diagnosis of a missing MISSION_START."""
        if rejection.reason == "bad_signature" and rejection.system_id == SERVICE_SYSTEM_ID:
            self._service_signature_failures += 1
        count = self._rejections.add(rejection.reason)
        if count:
            self._report_rejected(rejection.reason, count)

    def _report_held_rejections(self) -> None:
        for reason, count in self._rejections.due():
            self._report_rejected(reason, count)

    def _report_rejected(self, reason: str, count: int) -> None:
        if self._phase is not Phase.DONE:
            text = f"link rejected {count} frame(s): {reason}"
            self._event(text, MAV_SEVERITY_WARNING)

    def _announce(self) -> None:
        self.link.send(Heartbeat(is_guidance=False, active=self._started), self.guidance_peer)
        self.link.send(self.announcement, self.guidance_peer)

    def handle_message(self, rx: Received) -> None:
        """Take in one message (setpoint, command), without acting on the descent phase."""
        msg = rx.message
        if isinstance(msg, Setpoint):
            if rx.system_id != self._guidance_system:
                self.counters.events["setpoint_from_other_system"] += 1
                return
            reason = self.accept_setpoint(msg)
            if reason is not None:
                self.counters.events[reason] += 1
        elif isinstance(msg, CommandRequest):
            self._on_command(rx, msg)
        elif isinstance(msg, Heartbeat):
            pass
        elif isinstance(msg, StatusText) and rx.system_id == SERVICE_SYSTEM_ID:
            self.counters.events["status_from_service"] += 1
            if msg.text != self._service_said:
                log.warning("%s: the service says: %s", self.config.name, msg.text)
            self._service_said = msg.text
        else:
            self.counters.events["ignored_" + type(msg).__name__] += 1

    def _on_command(self, rx: Received, msg: CommandRequest) -> None:
        if msg.target_system not in (0, self.config.system_id):
            self.counters.events["command_for_other_system"] += 1
            return
        if msg.command is Command.MISSION_START:
            self.guidance_peer, self._guidance_system = rx.peer, rx.system_id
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

    def accept_setpoint(self, sp: Setpoint) -> str | None:
        """Take ``sp`` as the freshest setpoint, or return why it is refused: from the future,
        not newer than the freshest, or beyond ten times the thrust box (no sane guidance asks
        that; the box itself clips what is applied)."""
        if sp.time_s > self.lander.state.t_s + 1e-9:
            return "setpoint_from_future"
        if self._latest is not None and sp.time_s <= self._latest.time_s:
            return "setpoint_stale_or_duplicate"
        limit = self._setpoint_limits[sp.kind]
        value = sp.value.tolist() if isinstance(sp.value, np.ndarray) else list(sp.value)
        if len(value) != 2 or not (abs(value[0]) <= limit[0] and abs(value[1]) <= limit[1]):
            return "setpoint_out_of_envelope"  # (NaN is beyond every limit)
        self._latest = sp
        return None

    # -- control ---------------------------------------------------------------------------
    def _force_of(self, sp: Setpoint, sample: NavSample) -> np.ndarray:
        if sp.kind is SetpointKind.ACCELERATION:
            return np.asarray(sp.value, dtype=float) * sample.mass_kg
        return np.asarray(sp.value, dtype=float)

    def _fallback_force(self, sample: NavSample) -> np.ndarray:
        """The onboard law's thrust for ``sample``. Its state (the filter's disturbance
        estimate) carries over consecutive fallback samples and restarts after guided ones."""
        if self._fallback_cache is not None and self._fallback_cache[0] == sample.time_ms:
            return self._fallback_cache[1]
        obs = _observation(sample)
        if self._fallback_state is None:
            self._fallback_state = self._fallback.reset(self._problem, obs)
        self._fallback_state, force, _ = self._fallback.step(
            self._fallback_state, obs, self._problem
        )
        self._fallback_cache = (sample.time_ms, force)
        return force

    def _command(self, sample: NavSample) -> np.ndarray:
        latest = None if self._latest is None else self._latest.time_s
        mission = self.scenario.mission
        mode = select_mode(
            sample.time_s, latest, self.config.failsafe, mission.dt_s, mission.tf_s - sample.time_s
        )
        if mode is not self._mode and self._phase is Phase.DESCENDING:
            if mode is Mode.HOLD:
                self._event("setpoints stale: holding the last setpoint", MAV_SEVERITY_WARNING)
            elif mode is Mode.FALLBACK:
                self._event("setpoint loss: onboard fallback law engaged", MAV_SEVERITY_WARNING)
            elif self.counters.modes[Mode.GUIDED.value]:
                self._event("guidance setpoints restored")
            else:
                self._event("guidance setpoints engaged")
        self._mode = mode
        if mode is Mode.FALLBACK or self._latest is None:
            return self._fallback_force(sample)
        self._fallback_state = None
        force = self._force_of(self._latest, sample)
        if self._latest.time_s < sample.time_s:  # flown past the state it answers
            force = self._guard.guard(force, _observation(sample))
        return force

    def _publish_state(self) -> NavSample:
        sample = self.lander.report()
        state = _state_of(sample)
        self.link.send(state, self.guidance_peer)
        if self._ground is not None:
            self._ground.on_sample(self._ground_sample(state, final=False))
        return sample

    def _ground_sample(self, state: VehicleState, final: bool) -> GroundSample:
        commanded, applied = (None, None) if self._flown is None else self._flown
        return GroundSample(state, commanded, applied, final)

    @property
    def latest_setpoint(self) -> Setpoint | None:
        """The freshest setpoint accepted so far."""
        return self._latest

    @property
    def descent_time_s(self) -> float | None:
        """Sim seconds since the descent began (the time of the latest state); ``None`` before
        the descent and after it. Link-fault outages are placed on this clock."""
        return self.lander.state.t_s if self._phase is Phase.DESCENDING else None

    # -- the event interface: the single-vehicle loop (``run``) and a fleet drive these --------
    @property
    def finished(self) -> bool:
        return self._phase is Phase.DONE

    def start(self) -> None:
        """Begin: announce now and every second until MISSION_START arrives."""
        now = self._clock()
        self._start_deadline = now + self.config.start_timeout_s
        self._announce()
        self._timer = now + 1.0

    def next_deadline(self) -> float | None:
        """Monotonic time of the next timer (re-announce, setpoint timeout, sample end);
        ``None`` once finished."""
        return None if self._phase is Phase.DONE else self._timer

    def on_message(self, rx: Received) -> None:
        if self._phase is Phase.DONE:
            return
        self._report_held_rejections()
        before = self._latest
        self.handle_message(rx)
        if self._phase is Phase.WAITING and self._started:
            self._begin_descent()
        elif self._phase is Phase.DESCENDING and self.pending_force is None:
            if self._aborted:
                self._finish()
            elif self._latest is not before and self._sample is not None:
                self._on_fresh_setpoint(self._sample)

    def on_timer(self) -> None:
        """Act on the timer if it is due (early calls do nothing)."""
        now = self._clock()
        if self._phase is Phase.DONE or now < self._timer or self.pending_force is not None:
            return
        self._report_held_rejections()
        if self._phase is Phase.WAITING:
            if now > self._start_deadline:
                self._fail_to_start()
                return
            self._announce()
            self._timer = min(now + 1.0, self._start_deadline + 1e-6)
        elif self._sample is None:  # the start phase has passed
            self._wall0 = now
            self._publish_sample()
        elif self.config.mode == "lockstep":  # no answer within the timeout: the failsafe flies
            self._advance(self._command(self._sample))
        else:
            self._advance(self._rows)

    def stop(self, reason: str = "stopped") -> None:
        """End the run now (a stop request): the summary says why."""
        if self._phase is Phase.WAITING:
            self.fail("stopped_before_start", f"{reason} before the mission started")
        elif self._phase is Phase.DESCENDING:
            self.pending_force = None  # a sample handed to a batch that will not fly
            self._event(f"run {reason} at sample {self.lander.step_index}", MAV_SEVERITY_WARNING)
            self._finish()

    # -- phases ----------------------------------------------------------------------------
    def _fail_to_start(self) -> None:
        """No MISSION_START in time: a key mismatch when the service's frames failed the
        signature check, the service's own word when it refused this vehicle, else no service
        heard."""
        waited = f"no MISSION_START within {self.config.start_timeout_s} s"
        failures = self._service_signature_failures
        if failures:
            self.fail(
                "key_mismatch",
                f"{waited}: {failures} frames from the service (system {SERVICE_SYSTEM_ID}) "
                "failed the signature check: this vehicle's key differs from the one the "
                "service holds for it",
            )
        elif self._service_said is not None:
            self.fail("refused", f"{waited}: the service says: {self._service_said}")
        else:
            check = getattr(self.link.transport, "connection_problem", None)
            problem = None if check is None else check()
            self.fail("no_mission_start", f"{waited}: {problem or 'is the service up?'}")

    def fail(self, reason: str, message: str) -> None:
        """End the run with a :class:`FlightError` in its summary."""
        self.pending_force = None
        self.error = FlightError(reason, message)
        log.error("%s failed: %s", self.config.name, self.error)
        self._phase = Phase.DONE
        if self._ground is not None:
            self._ground.set_mode(FlightMode.ENDED, on_ground=self.lander.done)

    def _finish(self) -> None:
        if self._aborted:
            self._event("mission aborted by command", MAV_SEVERITY_WARNING)
        landed = False
        if self.lander.done:  # the descent reached its end: say how it ended
            outcome = self.lander.outcome()
            landed = outcome.landed
            self._event(*_outcome_text(outcome))
        self._phase = Phase.DONE
        if self._ground is not None:
            mode = FlightMode.LANDED if landed else FlightMode.ENDED
            self._ground.set_mode(mode, on_ground=self.lander.done)

    def _begin_descent(self) -> None:
        self._phase = Phase.DESCENDING
        self._event("descent started")
        if self.config.mode == "realtime" and self.config.start_phase_s > 0.0:
            self._timer = self._clock() + self.config.start_phase_s
            return
        self._wall0 = self._clock()
        self._publish_sample()

    def _publish_sample(self) -> None:
        """Publish state k and arm the timer that ends its wait (lockstep) or sample (realtime)."""
        now = self._clock()
        if now - self._last_beat >= 1.0:
            self.link.send(Heartbeat(is_guidance=False, active=True), self.guidance_peer)
            self._last_beat = now
        sample = self._sample = self._publish_state()
        if self.config.mode == "lockstep":
            self._timer = now + self.config.lockstep_timeout_s
            if self._answers(sample):
                self._advance(self._command(sample))
            return
        step_wall = self.scenario.mission.dt_s / self.config.speed
        self._sample_start = self._wall0 + self.lander.step_index * step_wall
        self._timer = self._sample_start + step_wall
        self._rows = np.empty((self.scenario.mission.substeps, 2))
        self._rows[:] = self._command(sample)

    def _on_fresh_setpoint(self, sample: NavSample) -> None:
        if self.config.mode == "lockstep":
            if self._answers(sample):
                self._advance(self._command(sample))
            return
        # realtime: the new setpoint applies from the sub-step in which it arrived (ZOH)
        n = self.scenario.mission.substeps
        sub_wall = self.scenario.mission.dt_s / self.config.speed / n
        first = math.ceil((self._clock() - self._sample_start) / sub_wall)
        if first < n:
            self._rows[max(first, 0) :] = self._command(sample)

    def defer_steps(self, batch: list[VehicleRuntime] | None) -> None:
        """From now on hand each sample to fly to ``batch`` (the runtime appends itself, with
        :attr:`pending_force` set) instead of flying it; the owner of ``batch`` flies the
        batch's landers and then calls :meth:`complete_step` on each. ``None``: fly at once."""
        self._batch = batch

    def _advance(self, force: np.ndarray) -> None:
        """Fly the current sample with ``force`` and publish the next state, or finish."""
        self.counters.modes[self._mode.value] += 1
        if self._sample is not None:
            self._guard.flown(
                _observation(self._sample), force if force.ndim == 1 else force.mean(0)
            )
        if self._batch is not None:
            self.pending_force = force
            self._batch.append(self)
            return
        self.lander.step(force)
        self._stepped(force)

    def complete_step(self) -> None:
        """Carry on after the fleet flew the sample handed to its batch (the lander has taken
        :attr:`pending_force`): tell the ground link, publish the next state, or finish."""
        force, self.pending_force = self.pending_force, None
        if force is not None and self._phase is Phase.DESCENDING:
            self._stepped(force)

    def _stepped(self, force: np.ndarray) -> None:
        if self._ground is not None:
            self._tell_ground_flown(force)
        if self._after_sample is not None:
            self._after_sample()
        if self.lander.done or self._aborted:
            if self._ground is not None:
                final = _state_of(self.lander.report())
                self._ground.on_sample(self._ground_sample(final, final=True))
            self._finish()
        else:
            self._publish_sample()

    def _tell_ground_flown(self, force: np.ndarray) -> None:
        """The mode the sample was flown in (as counted) and its thrust, for the ground link."""
        assert self._ground is not None
        self._ground.set_mode(FAILSAFE_MODES[self._mode.value])
        rows = np.atleast_2d(received_command(force))  # as the lander flies it
        commanded = rows.mean(axis=0)
        applied = self.lander.applied_n(rows)
        self._flown = (
            (float(commanded[0]), float(commanded[1])),
            (float(applied[0]), float(applied[1])),
        )

    def _answers(self, sample: NavSample) -> bool:
        """True once the setpoint answering ``sample`` has arrived."""
        return self._latest is not None and self._latest.time_s >= sample.time_s

    # -- the single-vehicle loop -----------------------------------------------------------
    def run(self, stop: threading.Event | None = None) -> VehicleSummary:
        """Fly to the end on this thread; returns the summary (also after a failure)."""
        stop = stop or threading.Event()
        try:
            self.start()
            while not self.finished:
                if stop.is_set():
                    self.stop()
                    break
                deadline = self.next_deadline()
                assert deadline is not None
                try:  # whatever is queued is handled first, even past the deadline
                    rx = self.link.recv(min(max(deadline - self._clock(), 0.0), STOP_POLL_S))
                except TransportTimeout:
                    self.on_timer()
                    continue
                self.on_message(rx)
        except Exception as err:  # the summary must still be written
            self.fail(type(err).__name__, str(err))
        return self.summary()

    def summary(self) -> VehicleSummary:
        """The flight so far (final once :attr:`finished`)."""
        cfg = self.config
        return VehicleSummary(
            vehicle=cfg.name,
            case=cfg.case_id,
            ic=cfg.ic_index,
            seed=cfg.seed,
            mode=cfg.mode,
            error=self.error,
            events=tuple(self.events),
            failsafe_samples=dict(self.counters.modes),
            counters=dict(self.counters.events),
            onboard_guard_interventions=self._guard.interventions,
            decode_rejections=dict(self.link.rejections),
            outcome=self.lander.outcome() if self.lander.step_index > 0 else None,
        )


def _outcome_text(outcome: Outcome) -> tuple[str, int]:
    """The outcome as one STATUSTEXT and its severity: NOTICE for a landing, CRITICAL for a
    crash, ERROR for any other descent that did not land."""
    figures = f"miss {outcome.miss_m:.2f} m, speed {outcome.touchdown_speed_m_s:.2f} m/s"
    if outcome.landed:
        return f"landed: {figures}", MAV_SEVERITY_NOTICE
    if outcome.crashed:
        return f"crashed: {figures}", MAV_SEVERITY_CRITICAL
    return f"not landed: {figures}", MAV_SEVERITY_ERROR


def _state_of(sample: NavSample) -> VehicleState:
    return VehicleState(
        sample.time_s, sample.r_m, sample.v_m_s, sample.mass_kg, sample.propellant_kg
    )


def _observation(sample: NavSample) -> Observation:
    return Observation(sample.time_s, sample.r_m, sample.v_m_s, sample.mass_kg)
