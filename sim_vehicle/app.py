"""The fleet of SITL vehicles, as one entry (``pdg vehicle``, and ``pdg demo`` and ``pdg
faults`` beneath): one lander per initial condition, its link, tlog and summary.

All vehicles of one process share one zenoh session and fly on one thread when their transports
allow (:mod:`sim_vehicle.fleet`). Each writes ``<name>.tlog``, ``<name>.json`` (a
:class:`FlightSummary`, with the same outcome fields as ``pdg simulate``) and ``<name>.npz``
(its trajectory), the last two checkpointed as it flies (:mod:`sim_vehicle.checkpoint`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np

from pdg_errors import ConfigError
from protocol import links
from protocol.faults import FaultyTransport
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, vehicle_codec, vehicle_transport
from protocol.signing import Signing
from protocol.zenoh_transport import ZenohFleetInbox, open_session
from service.guidance import DEFAULT_LAW
from sim_vehicle.checkpoint import CheckpointSchedule, replace_atomically
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.failsafe import FailsafeConfig
from sim_vehicle.fleet import can_fly_together, fly_fleet
from sim_vehicle.ground import GROUND_LINK_ID, GroundStation, GroundVehicle, ground_params
from sim_vehicle.runtime import FlightError, VehicleConfig, VehicleRuntime, VehicleSummary
from sim_vehicle.scenario import InitialState, Scenario, load_scenario
from sim_vehicle.site import LandingSite
from sim_vehicle.tlog import TlogWriter
from sim_vehicle.vehicle_files import check_name_prefix, check_vehicle_files

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VehicleRunConfig:
    """One run of the fleet: which descents (scenario, case, ICs, seed), how they are clocked
    (mode, speed, timeouts, failsafe hold), who they are (name prefix, system ids), where they
    write, and their link."""

    scenario_path: Path | None = None
    case_id: int = 1
    ics: tuple[int, ...] | None = None  # None: every IC of the case
    seed: int = 0
    mode: Literal["lockstep", "realtime"] = "lockstep"
    speed: float = 1.0
    lockstep_timeout_s: float = 1.0
    start_timeout_s: float = 30.0
    hold_s: float = 0.5
    name_prefix: str = "lander"
    first_system_id: int = 1
    system_ids: tuple[int, ...] | None = None
    """One MAVLink system id per IC of ``ics``; ``None``: ``first_system_id + ic``."""
    law_label: str = DEFAULT_LAW
    out_dir: Path = Path("out")
    disturbance: bool = True
    link: LinkOptions = field(default_factory=LinkOptions)
    gcs_udp: tuple[str, int] | None = None
    """Ground tools: vehicle IC i streams its telemetry to (host, port + i)."""
    gcs_linger_s: float = 5.0
    """How long the ground endpoints stay up after the last descent ends [s]."""
    site: LandingSite | None = None
    """The landing site ground stations see; None: the scenario's ``[site]``."""

    def __post_init__(self) -> None:
        check_name_prefix(self.name_prefix)


def vehicle_name(prefix: str, case_id: int, ic: int) -> str:
    return f"{prefix}-c{case_id}-{ic:02d}"


def ground_station(
    config: VehicleRunConfig,
    scenario: Scenario,
    ic: int,
    system_id: int,
    key: bytes | None = None,
) -> contextlib.AbstractContextManager[GroundStation | None]:
    """Vehicle ``ic``'s ground-tool endpoint, streaming to ``gcs_udp`` port + ``ic``, not yet
    started; or none. Signed with the vehicle's own ``key`` when it has one, else like the
    guidance link."""
    if config.gcs_udp is None:
        return contextlib.nullcontext()
    host, port = config.gcs_udp
    if not 0 < port + ic <= 65535:
        raise ConfigError("--gcs-udp", f"port {port} + IC {ic} is not a UDP port")
    if host == "::1":
        bind = ("::1", 0)
    elif host == "localhost" or host.startswith("127."):
        bind = ("127.0.0.1", 0)
    else:  # a GCS on another machine: listen on every interface for its requests
        bind = ("0.0.0.0", 0)
    params = ground_params(system_id, config.hold_s, scenario)
    signing = (
        Signing(key, GROUND_LINK_ID) if key is not None else config.link.signing(GROUND_LINK_ID)
    )
    vehicle = GroundVehicle.of(scenario)
    return GroundStation(
        system_id, bind, (host, port + ic), signing, params=params, vehicle=vehicle
    )


def link_fault_rng(config: VehicleRunConfig, ic: int) -> np.random.Generator:
    """Vehicle ``ic``'s own fault stream, apart from its dynamics' ``ic_rng``."""
    return np.random.default_rng([config.seed, config.case_id, ic, 7])


@dataclass(frozen=True)
class FlightSummary:
    """One vehicle of a run, as its ``<name>.json`` records it: the runtime's summary with the
    law, the initial state, the wall time, and the ground endpoint's and injected link
    faults' counters (None where there were none)."""

    vehicle: VehicleSummary
    law: str
    initial: InitialState
    wall_s: float
    ground: dict[str, Any] | None = None
    link_faults: dict[str, dict[str, int]] | None = None

    @property
    def landed(self) -> bool:
        return self.vehicle.landed

    @property
    def error(self) -> FlightError | None:
        return self.vehicle.error

    def as_dict(self) -> dict[str, Any]:
        record = self.vehicle.as_dict()
        if self.ground is not None:
            record["ground"] = self.ground
        if self.link_faults is not None:
            record["link_faults"] = self.link_faults
        record.update(
            law=self.law,
            rx0_m=self.initial.rx_m,
            rz0_m=self.initial.rz_m,
            vx0_m_s=self.initial.vx_m_s,
            vz0_m_s=self.initial.vz_m_s,
            wall_s=self.wall_s,
        )
        return record


@dataclass
class Flight:
    """One vehicle of a run: its runtime, and the summary and trajectory it writes, as
    checkpoints while it flies (:meth:`checkpoint_if_due`) and finally when it ends
    (:meth:`finish`)."""

    config: VehicleRunConfig
    initial: InitialState
    runtime: VehicleRuntime
    ground: GroundStation | None
    started_s: float
    checkpoints: CheckpointSchedule = field(init=False)

    def __post_init__(self) -> None:
        self.checkpoints = CheckpointSchedule.spread(
            time.monotonic(), self.runtime.config.system_id
        )

    def checkpoint_if_due(self) -> None:
        """Write the flight so far, marked incomplete, when a checkpoint is due or the descent
        has just flown its last sample; a failed write is logged, and the flight flies on."""
        if not (self.runtime.lander.done or self.checkpoints.due(time.monotonic())):
            return
        try:
            self._write(self._summary(), complete=False)
        except OSError as err:
            log.warning("%s: checkpoint not written: %s", self.runtime.config.name, err)

    def finish(self) -> FlightSummary:
        """Write the vehicle's final JSON summary and trajectory; return the summary."""
        self.config.out_dir.mkdir(parents=True, exist_ok=True)
        summary = self._summary()
        self._write(summary, complete=True)
        return summary

    def _summary(self) -> FlightSummary:
        config, runtime = self.config, self.runtime
        return FlightSummary(
            vehicle=runtime.summary(),
            law=config.law_label,
            initial=self.initial,
            wall_s=time.perf_counter() - self.started_s,
            ground=None if self.ground is None else _ground_record(self.ground),
            link_faults=links.link_fault_summary(runtime.link.transport),
        )

    def _write(self, summary: FlightSummary, complete: bool) -> None:
        """Replace ``<name>.npz`` (the trajectory), then ``<name>.json`` (``summary``, whether
        it is ``complete``, and the sim time it reaches, ``sim_t_s``), so that the trajectory
        on disk always reaches the summary's sim time."""
        lander, name = self.runtime.lander, self.runtime.config.name
        tr = lander.trajectory()

        def write_trajectory(file: IO[bytes]) -> None:
            np.savez(
                file, t_s=tr.t_s, r_m=tr.r_m, v_m_s=tr.v_m_s, mass_kg=tr.mass_kg, force_n=tr.force_n
            )

        replace_atomically(self.config.out_dir / f"{name}.npz", write_trajectory)
        record = {**summary.as_dict(), "complete": complete, "sim_t_s": lander.state.t_s}
        text = (json.dumps(record, indent=1) + "\n").encode()
        replace_atomically(self.config.out_dir / f"{name}.json", lambda f: f.write(text))


def _ground_record(station: GroundStation) -> dict[str, Any]:
    """The summary's ``ground``: where the endpoint listened and streamed, and its counters."""
    host, port = station.local_address
    return {"listen": f"{host}:{port}", "remote": station.remote, **station.counters.as_dict()}


def open_flight(
    stack: contextlib.ExitStack,
    config: VehicleRunConfig,
    scenario: Scenario,
    ic: int,
    session: Any,
    start_phase_s: float = 0.0,
    fleet_inbox: ZenohFleetInbox | None = None,
) -> Flight:
    """Open vehicle ``ic``'s tlog, transport and ground endpoint on ``stack``."""
    name = vehicle_name(config.name_prefix, config.case_id, ic)
    check_vehicle_files(config.out_dir, name)
    identity = links.vehicle_identity(config.link, name)
    system_id = config.first_system_id + ic
    if identity is not None:  # its own: allocated with the fleet's credentials
        system_id = identity.key.system_id
    elif config.system_ids is not None and config.ics is not None:
        system_id = config.system_ids[config.ics.index(ic)]
    vc = VehicleConfig(
        name=name,
        system_id=system_id,
        case_id=config.case_id,
        ic_index=ic,
        seed=config.seed,
        mode=config.mode,
        speed=config.speed,
        lockstep_timeout_s=config.lockstep_timeout_s,
        start_timeout_s=config.start_timeout_s,
        start_phase_s=start_phase_s,
        failsafe=FailsafeConfig(config.hold_s),
        out_dir=config.out_dir,
    )
    initial = scenario.case(config.case_id).initial_states[ic]
    started = time.perf_counter()
    tlog = stack.enter_context(TlogWriter(config.out_dir / f"{name}.tlog"))
    login = None if identity is None else identity.login
    transport = vehicle_transport(config.link, name, session, fleet_inbox, login)
    stack.enter_context(transport)
    own_key = None if identity is None else identity.key.key
    ground = stack.enter_context(ground_station(config, scenario, ic, system_id, own_key))
    if ground is not None:
        ground.start()  # visible from now on, in standby
        host, port = ground.local_address
        log.info("%s: ground link to %s, requests on %s:%d", name, ground.remote, host, port)
    # downlink faults on what the vehicle sends, uplink on what it receives; the wrapper owns
    # only ``transport``, which the stack closes.
    faulty = links.with_link_faults(config.link, transport, link_fault_rng(config, ic))
    link = MavlinkLink(faulty, vehicle_codec(config.link, system_id, identity), tlog.write)

    def after_sample() -> None:  # each flown sample: the tlog flushed, the files checkpointed
        tlog.flush()
        flight.checkpoint_if_due()

    runtime = VehicleRuntime(
        vc,
        scenario,
        initial,
        link,
        ic_rng(config.seed, config.case_id, ic),
        after_sample=after_sample,
        ground=ground,
    )
    if isinstance(faulty, FaultyTransport):  # outages are placed on the descent's sim clock
        faulty.set_outage_clock(lambda: runtime.descent_time_s)
    flight = Flight(config, initial, runtime, ground, started)
    return flight


def per_case(config: VehicleRunConfig, case_ids: Sequence[int] | None) -> list[VehicleRunConfig]:
    """``config`` once per case of ``case_ids`` (``None``: every case of its scenario), with
    MAVLink system ids numbered on across the cases, so that no two vehicles share one."""
    scenario = load_scenario(config.scenario_path)
    ids = [c.id for c in scenario.cases] if case_ids is None else list(case_ids)
    out, next_id = [], config.first_system_id
    for case_id in ids:
        ics = ics_of(config.ics, scenario, case_id, config.gcs_udp)
        out.append(
            replace(
                config,
                case_id=case_id,
                ics=ics,
                system_ids=tuple(range(next_id, next_id + len(ics))),
            )
        )
        next_id += len(ics)
    return out


def ics_of(
    ics: tuple[int, ...] | None,
    scenario: Scenario,
    case_id: int,
    gcs_udp: tuple[str, int] | None = None,
) -> tuple[int, ...]:
    """The IC indexes ``ics`` of case ``case_id`` (``None``: all); an index the case does not
    have is a :class:`ConfigError` ``ics``, and one whose ground port (``gcs_udp`` port + IC)
    is past 65535 a :class:`ConfigError` ``--gcs-udp``, both before anything is opened."""
    n = len(scenario.case(case_id).initial_states)
    if ics is None:
        ics = tuple(range(n))
    bad = [i for i in ics if not 0 <= i < n]
    if bad:
        raise ConfigError("ics", f"case {case_id} has ICs 0..{n - 1}; got {bad}")
    if gcs_udp is not None and ics and gcs_udp[1] + max(ics) > 65535:
        raise ConfigError(
            "--gcs-udp",
            f"IC {max(ics)} would stream to port {gcs_udp[1]} + {max(ics)}, past 65535; "
            f"use a port <= {65535 - max(ics)}",
        )
    return ics


def fly_all(config: VehicleRunConfig, stop: threading.Event) -> list[FlightSummary]:
    """Fly every IC of the run; returns the summaries in IC order (see :func:`fly_runs`)."""
    return fly_runs([config], stop)[0]


def fly_runs(
    configs: Sequence[VehicleRunConfig],
    stop: threading.Event,
    watch: Callable[[list[VehicleRuntime]], None] | None = None,
) -> list[list[FlightSummary]]:
    """Fly every IC of every run as one fleet: one thread for all when their transports allow
    (zenoh, one session: the first run's), else a thread each (UDP). The runs may differ in
    everything but the transport (link faults, names, system ids, output folders).

    ``watch``, if given, runs on a thread of its own with every vehicle's runtime while they
    fly (``pdg faults`` uses it to restart the service mid-descent). Returns the summaries per
    run, in IC order.
    """
    planned: list[tuple[VehicleRunConfig, Scenario, int]] = []
    for config in configs:
        scenario = load_scenario(config.scenario_path)
        if not config.disturbance:
            scenario = replace(scenario, disturbance=scenario.disturbance.off)
        if config.site is not None:
            scenario = replace(scenario, site=config.site)
        ics = ics_of(config.ics, scenario, config.case_id, config.gcs_udp)
        planned.extend((config, scenario, ic) for ic in ics)
    first = configs[0]
    with contextlib.ExitStack() as stack:
        session, inbox = None, None
        # one session for all, unless each vehicle has its own zenoh identity
        if first.link.transport == "zenoh" and first.link.credentials is None:
            session = open_session(first.link.zenoh("vehicle"))
            stack.callback(session.close)
            inbox = stack.enter_context(ZenohFleetInbox(session))
        flights = []
        for k, (config, scenario, ic) in enumerate(planned):
            # realtime: the vehicles' samples are spread evenly over one sample period
            period = scenario.mission.dt_s / config.speed if config.mode == "realtime" else 0.0
            flights.append(
                open_flight(stack, config, scenario, ic, session, period * k / len(planned), inbox)
            )
        runtimes = [f.runtime for f in flights]
        watcher = None
        if watch is not None:
            watcher = threading.Thread(target=watch, args=(runtimes,), daemon=True)
            watcher.start()
        if can_fly_together(runtimes):
            pump = None if inbox is None else inbox.pump
            wakes = getattr(inbox, "set_notify", None)  # an inbox that can wake the fleet
            fly_fleet(runtimes, stop, pump=pump, pump_wakes=wakes)
        else:
            threads = [threading.Thread(target=r.run, args=(stop,), daemon=True) for r in runtimes]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        if watcher is not None:
            watcher.join()
        summaries = [f.finish() for f in flights]
        if any(f.ground is not None for f in flights):  # on the ground, still visible
            stop.wait(max(f.config.gcs_linger_s for f in flights))
    return [[s for s, f in zip(summaries, flights, strict=True) if f.config is c] for c in configs]


def run(configs: Sequence[VehicleRunConfig], stop: threading.Event) -> int:
    """``pdg vehicle``: fly every run of ``configs`` as one fleet until done or ``stop``; exit
    code 0 only when every vehicle landed."""
    summaries = [s for run in fly_runs(configs, stop) for s in run]
    for s in summaries:
        outcome = s.vehicle.outcome
        miss = float("nan") if outcome is None else outcome.miss_m
        log.info("%s: landed=%s miss=%.3g m error=%s", s.vehicle.vehicle, s.landed, miss, s.error)
    return 0 if all(s.landed for s in summaries) else 1
