"""``pdg vehicle``: one SITL lander per initial condition, each a thread of this process.

All vehicles of one process share one zenoh session. Each writes ``<name>.tlog``,
``<name>.json`` (the same record fields as ``pdg simulate``) and ``<name>.npz`` (trajectory).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pdg import links  # --- link faults ---
from pdg.closed_loop import ic_rng
from pdg.links import LinkOptions, vehicle_codec, vehicle_transport
from pdg.service_cmd import install_stop_handlers
from protocol.link import MavlinkLink
from protocol.zenoh_transport import open_session
from service.guidance import DEFAULT_LAW
from sim_vehicle.failsafe import FailsafeConfig
from sim_vehicle.ground import GroundStation, ground_params
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime, write_summary
from sim_vehicle.scenario import Scenario, load_scenario
from sim_vehicle.tlog import TlogWriter

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VehicleRunConfig:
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
    law_label: str = DEFAULT_LAW
    out_dir: Path = Path("out")
    disturbance: bool = True
    link: LinkOptions = field(default_factory=LinkOptions)
    gcs_udp: tuple[str, int] | None = None  # ground tools: vehicle ic streams to port + ic


def vehicle_name(prefix: str, case_id: int, ic: int) -> str:
    return f"{prefix}-c{case_id}-{ic:02d}"


def ground_station(
    config: VehicleRunConfig, scenario: Scenario, ic: int, system_id: int
) -> contextlib.AbstractContextManager[GroundStation | None]:
    """Vehicle ``ic``'s ground-tool endpoint, streaming to ``gcs_udp`` port + ``ic``; or none."""
    if config.gcs_udp is None:
        return contextlib.nullcontext()
    host, port = config.gcs_udp
    if not 0 < port + ic <= 65535:
        raise ValueError(f"--gcs-udp port {port} + ic {ic} is not a UDP port")
    if host == "::1":
        bind = ("::1", 0)
    elif host == "localhost" or host.startswith("127."):
        bind = ("127.0.0.1", 0)
    else:  # a GCS on another machine: listen on every interface for its requests
        bind = ("0.0.0.0", 0)
    params = ground_params(system_id, config.hold_s, scenario)
    return GroundStation(system_id, bind, (host, port + ic), params=params)


# --- link faults (protocol.faults) ---
def link_fault_rng(config: VehicleRunConfig, ic: int) -> np.random.Generator:
    """Vehicle ``ic``'s own fault stream, apart from its dynamics' ``ic_rng``."""
    return np.random.default_rng([config.seed, config.case_id, ic, 7])


# --- end link faults ---


def fly_one(
    config: VehicleRunConfig,
    scenario: Scenario,
    ic: int,
    session: Any,
    stop: threading.Event,
) -> dict[str, Any]:
    name = vehicle_name(config.name_prefix, config.case_id, ic)
    system_id = config.first_system_id + ic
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
        failsafe=FailsafeConfig(config.hold_s),
        out_dir=config.out_dir,
    )
    initial = scenario.case(config.case_id).initial_states[ic]
    rng = ic_rng(config.seed, config.case_id, ic)
    start = time.perf_counter()
    with (
        TlogWriter(config.out_dir / f"{name}.tlog") as tlog,
        vehicle_transport(config.link, name, session) as transport,
        ground_station(config, scenario, ic, system_id) as ground,
    ):
        link = MavlinkLink(transport, vehicle_codec(config.link, system_id), tlog.write)
        # --- link faults: downlink on what the vehicle sends, uplink on what it receives. The
        # wrapper owns nothing but ``transport``, which its own ``with`` closes. Outages are on
        # wall seconds since here: the sim clock is not visible at the transport. ---
        link.transport = links.with_link_faults(config.link, transport, link_fault_rng(config, ic))
        # --- end link faults ---
        runtime = VehicleRuntime(
            vc, scenario, initial, link, rng, after_sample=tlog.flush, ground=ground
        )
        summary = runtime.run(stop)
    if ground is not None:
        summary["ground"] = ground.counters.as_dict()
    link_faults = links.link_fault_summary(link.transport)  # --- link faults ---
    if link_faults is not None:
        summary["link_faults"] = link_faults
    summary.update(
        law=config.law_label,
        rx0_m=initial.rx_m,
        rz0_m=initial.rz_m,
        vx0_m_s=initial.vx_m_s,
        vz0_m_s=initial.vz_m_s,
        wall_s=time.perf_counter() - start,
    )
    write_summary(summary, config.out_dir / f"{name}.json")
    tr = runtime.lander.trajectory()
    np.savez(
        config.out_dir / f"{name}.npz",
        t_s=tr.t_s,
        r_m=tr.r_m,
        v_m_s=tr.v_m_s,
        mass_kg=tr.mass_kg,
        force_n=tr.force_n,
    )
    return summary


def fly_all(config: VehicleRunConfig, stop: threading.Event) -> list[dict[str, Any]]:
    scenario = load_scenario(config.scenario_path)
    if not config.disturbance:
        scenario = replace(scenario, disturbance=scenario.disturbance.off)
    n = len(scenario.case(config.case_id).initial_states)
    ics = config.ics if config.ics is not None else tuple(range(n))
    results: dict[int, dict[str, Any]] = {}
    with contextlib.ExitStack() as stack:
        session = None
        if config.link.transport == "zenoh":
            session = open_session(config.link.zenoh("vehicle"))
            stack.callback(session.close)

        def worker(ic: int) -> None:
            try:
                results[ic] = fly_one(config, scenario, ic, session, stop)
            except Exception as err:  # reported in the summary, never lost
                log.exception("vehicle ic %d failed", ic)
                results[ic] = {"case": config.case_id, "ic": ic, "error": repr(err)}

        threads = [threading.Thread(target=worker, args=(ic,), daemon=True) for ic in ics]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    return [results[ic] for ic in ics]


def run(config: VehicleRunConfig, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        install_stop_handlers(stop)
    summaries = fly_all(config, stop)
    failed = [s for s in summaries if s.get("error") or not s.get("landed")]
    for s in summaries:
        log.info(
            "%s: landed=%s miss=%.3g m error=%s",
            s.get("vehicle", s.get("ic")),
            s.get("landed"),
            s.get("miss_m", float("nan")),
            s.get("error"),
        )
    return 0 if not failed else 1
