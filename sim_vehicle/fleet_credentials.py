"""``pdg credentials``: one identity per vehicle of a fleet, and what the service and a zenoh
router need to know them (:mod:`protocol.credentials`).

The vehicles are named as ``pdg vehicle`` names them (prefix, case, IC), for the same scenario,
cases and ICs, plus any names given outright; system ids are allocated once, here, so that no
two vehicles of the fleet share one, whichever processes fly them.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from protocol.credentials import write_fleet_credentials
from sim_vehicle.app import ics_of, vehicle_name
from sim_vehicle.scenario import load_scenario
from sim_vehicle.vehicle_files import check_name_prefix


@dataclass(frozen=True)
class CredentialsConfig:
    out: Path
    scenario_path: Path | None = None
    case_ids: tuple[int, ...] | None = (1,)
    """Cases whose ICs become vehicles; None: every case; ``()``: none (only ``names``)."""
    ics: tuple[int, ...] | None = None
    name_prefix: str = "lander"
    names: tuple[str, ...] = ()
    router_listen: str = "tcp/0.0.0.0:7447"


def fleet_names(config: CredentialsConfig) -> list[str]:
    """Every vehicle name of the fleet, in order, without repeats."""
    check_name_prefix(config.name_prefix)
    scenario = load_scenario(config.scenario_path)
    cases = [c.id for c in scenario.cases] if config.case_ids is None else config.case_ids
    names = [
        vehicle_name(config.name_prefix, case_id, ic)
        for case_id in cases
        for ic in ics_of(config.ics, scenario, case_id)
    ]
    return list(dict.fromkeys([*names, *config.names]))


def run(config: CredentialsConfig) -> int:
    names = fleet_names(config)
    write_fleet_credentials(config.out, names, router_listen=config.router_listen)
    print(
        f"wrote credentials for {len(names)} vehicles to {config.out}: give the service "
        f"--keystore {config.out / 'guidance'}, each vehicle process --credentials with its own "
        f"files of {config.out / 'vehicles'}, a zenohd router {config.out / 'router'}",
        file=sys.stderr,
    )
    return 0
