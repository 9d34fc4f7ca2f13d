"""The ``pdg`` command line: it parses flags and calls each command's ``run``; nothing else.

Product commands fly, serve and analyse descents; ``pdg lab ...`` holds the benchmarks and
experiments, built on the same public entries. One grammar throughout: ``--case {N,all}``,
``--ics {I,J,...,all}``, ``--json FILE|-``, ``--plots DIR``, ``--out DIR``, ``--seed N``. A bad
value is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from pdg_errors import PdgError
from sim_vehicle import outcome

LANDED_HELP = (
    "'landed' means: never below zf - "
    f"{outcome.FLOOR_TOLERANCE_M} m before tf; at tf ||r - r*|| <= {outcome.MISS_TOLERANCE_M} m "
    f"and ||v|| <= {outcome.SPEED_TOLERANCE_M_S} m/s; glide-slope margin tan(theta)(rz - zf) - "
    f"|rx| >= -{outcome.CONE_TOLERANCE_M} m at every sample; every commanded thrust inside the "
    "box. 'crashed' means ground contact (rz <= 0). An axis is saturated in a sample when "
    f"|F| >= {outcome.SATURATION_FRACTION:.0%} of its limit."
)
LAB_COMMANDS = (
    "bench", "capacity", "floor", "fuzz", "flood", "compare", "reproduce", "families", "mismatch",
)  # fmt: skip
REALTIME_COMMANDS = {"service", "vehicle", "demo", "faults", "bench", "capacity", "floor", "flood"}
LOGGED_TO_OUT = {"vehicle", "demo", "faults", "bench"}
"""Commands whose output folder also gets their log, ``OUT/pdg.log``."""
"""Commands whose loops run against the wall clock get the interpreter tuning of
:func:`_tune_interpreter`."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, exit status 2, like every
    other bad value (the usage is in ``--help``). Its subcommands' parsers are of this class."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# -- value types: each raises ArgumentTypeError, which argparse turns into one line, exit 2 --
def _cases(value: str) -> tuple[int, ...] | None:
    if value == "all":
        return None
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError("use a case id (1, 2, 3, ...) or 'all'") from None
    if number < 1:
        raise argparse.ArgumentTypeError("case ids start at 1")
    return (number,)


def _ics(value: str) -> tuple[int, ...] | None:
    if value == "all":
        return None
    try:
        ics = tuple(int(x) for x in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("use IC indexes, e.g. 0,5,10, or 'all'") from None
    if any(i < 0 for i in ics):
        raise argparse.ArgumentTypeError("IC indexes start at 0")
    return ics


def _number(low: float, *, inclusive: bool = True) -> Callable[[str], float]:
    def parse(value: str) -> float:
        try:
            number = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError("must be a number") from None
        if not math.isfinite(number) or number < low or (not inclusive and number == low):
            raise argparse.ArgumentTypeError(f"must be {'>=' if inclusive else '>'} {low:g}")
        return number

    return parse


_positive = _number(0.0, inclusive=False)
_non_negative = _number(0.0)


def _probability(value: str) -> float:
    number = _non_negative(value)
    if number > 1.0:
        raise argparse.ArgumentTypeError("must be a probability in [0, 1]")
    return number


def _integer(low: int) -> Callable[[str], int]:
    def parse(value: str) -> int:
        try:
            number = int(value)
        except ValueError:
            raise argparse.ArgumentTypeError("must be an integer") from None
        if number < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}")
        return number

    return parse


def _port(value: str) -> int:
    number = _integer(1)(value)
    if number > 65535:
        raise argparse.ArgumentTypeError("must be a port, 1 to 65535")
    return number


def _host_port(value: str) -> tuple[str, int]:
    host, sep, port = value.rpartition(":")
    if not sep:
        raise argparse.ArgumentTypeError("use HOST:PORT")
    return host or "127.0.0.1", _port(port)


def _site(value: str) -> tuple[float, float, float]:
    parts = value.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("use LAT,LON,ALT (degrees, degrees, metres)")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError("LAT,LON,ALT must be numbers") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError("LAT must lie in [-90, 90], LON in [-180, 180]")
    return lat, lon, alt


def _folder(value: str) -> Path:
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{value} exists and is not a folder")
    return path


def _json_target(value: str) -> str:
    if value != "-" and Path(value).is_dir():
        raise argparse.ArgumentTypeError(f"{value} is a folder; give a file, or - for stdout")
    return value


def _float_list(value: str) -> tuple[float, ...]:
    try:
        numbers = tuple(float(x) for x in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("use comma-separated numbers, e.g. 0,0.1,0.5") from None
    if not all(math.isfinite(x) and x >= 0 for x in numbers):
        raise argparse.ArgumentTypeError("every value must be a finite number >= 0")
    return numbers


def _seeds(value: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(x) for x in value.split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError("use comma-separated seeds, e.g. 0,1,2") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError("give distinct seeds >= 0, e.g. 0,1,2")
    return seeds


def _paths(value: str) -> tuple[Path, ...]:
    paths = tuple(Path(x) for x in value.split(",") if x)
    if not paths:
        raise argparse.ArgumentTypeError("give one or more files, comma-separated")
    return paths


def _names(choices: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    def parse(value: str) -> tuple[str, ...]:
        names = tuple(n for n in value.split(",") if n)
        unknown = [n for n in names if n not in choices]
        if unknown or not names:
            raise argparse.ArgumentTypeError(
                f"unknown {', '.join(unknown) or 'empty list'}; choose from {', '.join(choices)}"
            )
        return names

    return parse


def _law_params(value: str) -> dict[str, object]:
    try:
        params = json.loads(value)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON: {err}") from None
    if not isinstance(params, dict):
        raise argparse.ArgumentTypeError("must be a JSON object")
    return params


# -- flag groups, one meaning each ---------------------------------------------------------
def _add_case(p: argparse.ArgumentParser, default: tuple[int, ...] | None) -> None:
    shown = "all" if default is None else ",".join(map(str, default))
    p.add_argument(
        "--case", type=_cases, default=default, help=f"case id, or all (default {shown})"
    )


def _add_ics(p: argparse.ArgumentParser, default: tuple[int, ...] | None) -> None:
    shown = "all" if default is None else ",".join(map(str, default))
    p.add_argument(
        "--ics", type=_ics, default=default, help=f"IC indexes, e.g. 0,5,10, or all ({shown})"
    )


def _add_scenario(p: argparse.ArgumentParser, what: str = "scenario") -> None:
    p.add_argument("--scenario", type=Path, help=f"{what} TOML (default: the paper's)")


def _add_seed(p: argparse.ArgumentParser, what: str = "disturbance and fault") -> None:
    p.add_argument("--seed", type=_integer(0), default=0, help=f"{what} seed (default 0)")


def _add_json(p: argparse.ArgumentParser, what: str = "records") -> None:
    p.add_argument(
        "--json",
        dest="json_path",
        type=_json_target,
        metavar="FILE",
        help=f"write {what} to FILE, or - for stdout (the tables then go to stderr)",
    )


def _add_plots(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plots", type=_folder, metavar="DIR", help="write the figures as PNG into DIR")


def _add_out(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument(
        "--out",
        type=_folder,
        default=Path(default),
        metavar="DIR",
        help=f"output folder (default {default})",
    )


def _add_law(p: argparse.ArgumentParser) -> None:
    from service.guidance import DEFAULT_LAW, LAWS

    p.add_argument(
        "--law", default=DEFAULT_LAW, choices=sorted(LAWS), help=f"guidance law ({DEFAULT_LAW})"
    )


def _add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_link(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link (default: zenoh peer mode on loopback, no router)")
    g.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh", help="(zenoh)")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a zenoh JSON5 config")
    g.add_argument(
        "--zenoh-mode", choices=("peer", "client", "router"), default="peer", help="(peer)"
    )
    g.add_argument("--listen", action="append", default=[], help="zenoh endpoint, repeatable")
    g.add_argument("--connect", action="append", default=[], help="zenoh endpoint, repeatable")
    g.add_argument("--port", type=_port, default=7448, help="embedded loopback port (7448)")
    g.add_argument(
        "--udp-service",
        type=_host_port,
        default=("127.0.0.1", 14600),
        metavar="HOST:PORT",
        help="the service's UDP endpoint (127.0.0.1:14600)",
    )
    g.add_argument(
        "--key-file",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing key (hex, see keygen); or PDG_MAVLINK_KEY",
    )
    g.add_argument(
        "--insecure-no-signing",
        action="store_true",
        help="run the link unsigned (signing is on by default and needs a key)",
    )
    g.add_argument(
        "--keystore",
        type=Path,
        metavar="DIR",
        help="service: one key and zenoh login per vehicle (guidance/ of pdg credentials)",
    )
    g.add_argument(
        "--credentials",
        type=Path,
        metavar="DIR",
        help="vehicles: each one's own key, system id and zenoh login (vehicles/ of "
        "pdg credentials)",
    )


def _add_faults(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults (seeded by --seed; default: none)")
    g.add_argument("--loss", type=_probability, metavar="P", help="frame loss probability")
    g.add_argument("--latency-ms", type=_non_negative, metavar="X", help="one-way delay")
    g.add_argument("--jitter-ms", type=_non_negative, metavar="Y", help="+-jitter on the delay")
    g.add_argument(
        "--faults",
        type=Path,
        metavar="FILE",
        help="TOML with [faults.uplink] / [faults.downlink]; the flags above override it",
    )


def _add_flight(p: argparse.ArgumentParser) -> None:
    """What ``vehicle`` and ``demo`` share: which descents, how they are clocked, where to."""
    _add_case(p, (1,))
    _add_ics(p, None)
    _add_scenario(p)
    _add_seed(p)
    p.add_argument(
        "--mode", choices=("lockstep", "realtime"), default="lockstep", help="(lockstep)"
    )
    p.add_argument("--speed", type=_positive, default=1.0, help="realtime speed factor (1)")


# -- the parser ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pdg",
        description="Mars powered-descent guidance over MAVLink. Benchmarks and experiments: "
        "pdg lab --help.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="closed loop in-process, no network",
        description="Fly the scenario's initial conditions in-process. " + LANDED_HELP,
    )
    _add_case(p, None)
    _add_scenario(p)
    _add_seed(p, "disturbance")
    _add_law(p)
    p.add_argument("--law-params", type=_law_params, default={}, help="JSON gain overrides")
    p.add_argument("--no-disturbance", action="store_true", help="turn the disturbance off")
    _add_json(p)
    _add_plots(p)
    _add_quiet(p)
    p.add_argument(
        "--fuel-ratio",
        action="store_true",
        help="add fuel / fuel-optimal fuel per IC (solves the reference; needs pdg[convex])",
    )

    p = sub.add_parser("demo", help="service + one vehicle per IC over zenoh, no set-up needed")
    _add_flight(p)
    _add_law(p)
    p.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh", help="(zenoh)")
    _add_out(p, "out/demo")
    _add_plots(p)
    _add_faults(p)

    p = sub.add_parser("service", help="the guidance service (long-lived)")
    p.add_argument("--config", type=Path, metavar="FILE", help="service TOML: law per vehicle")
    p.add_argument("--stats", type=Path, metavar="FILE", help="JSON counters, 1/s and at exit")
    _add_link(p)

    p = sub.add_parser("vehicle", help="SITL landers, one per IC, as one fleet in one process")
    _add_flight(p)
    _add_out(p, "out/vehicle")
    p.add_argument("--name", default="lander", help="vehicle name prefix (lander)")
    p.add_argument(
        "--lockstep-timeout", type=_positive, default=1.0, help="seconds per setpoint (1)"
    )
    p.add_argument("--hold", type=_non_negative, default=0.5, help="failsafe hold [s] (0.5)")
    p.add_argument(
        "--start-timeout", type=_positive, default=30.0, help="wait for the service [s] (30)"
    )
    p.add_argument(
        "--gcs-udp",
        type=_host_port,
        metavar="HOST:PORT",
        help="ground link for MAVProxy, QGC, MAVSDK: the vehicle of IC i streams to "
        "HOST:PORT+i (IC 0 to PORT itself) and answers requests on its own port, logged and "
        "in its summary's ground.listen",
    )
    p.add_argument(
        "--gcs-linger",
        type=_non_negative,
        default=5.0,
        metavar="S",
        help="the ground link stays up S seconds after the descents end (5)",
    )
    p.add_argument(
        "--site",
        type=_site,
        metavar="LAT,LON,ALT",
        help="landing site shown to ground stations, in degrees and metres above the datum "
        "(default: the scenario's [site], Jezero crater)",
    )
    _add_link(p)
    _add_faults(p)

    p = sub.add_parser(
        "reference",
        help="fuel-optimal reference per IC (convex SOCP, disturbance off)",
        description="Solve the fuel-optimal descent for each IC by lossless convexification "
        "(cvxpy + Clarabel) and re-fly its thrust open loop with the disturbance off.",
    )
    _add_case(p, None)
    _add_scenario(p)
    _add_json(p)
    p.add_argument("--nodes", type=_integer(2), help="SOCP intervals (default tf / dt)")
    p.add_argument("--iterations", type=_integer(1), default=3, help="box linearisations (3)")
    p.add_argument("--lower-bound", action="store_true", help="also solve the certified bound")
    _add_quiet(p)

    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign over dispersed descents, in parallel",
        description="Fly one law over randomly dispersed initial states, vehicles and "
        "disturbances inside the scenario's envelope (its [dispersion] table); draws whose "
        "fuel-optimal reference is infeasible or not certified (relaxation not lossless, or "
        "its thrust does not land open loop) are counted apart and excluded from the landed "
        "rate. " + LANDED_HELP,
    )
    _add_law(p)
    p.add_argument("--law-params", type=_law_params, default={}, help="JSON gain overrides")
    p.add_argument("--draws", type=_integer(1), default=1000, help="number of draws (1000)")
    _add_seed(p, "campaign")
    p.add_argument(
        "--no-disturbance",
        action="store_true",
        help="fly every draw with its disturbance off (the same draws; a [truth] bias stays)",
    )
    p.add_argument("--workers", type=_integer(1), help="worker processes (default: CPU count)")
    _add_json(p, "the summary and records")
    _add_plots(p)
    p.add_argument("--no-reference", action="store_true", help="skip the fuel-optimal SOCP")
    p.add_argument(
        "--reference-nodes",
        type=_integer(2),
        help="SOCP intervals of the first solve (default 50; checked at 2x, refined at 500)",
    )
    p.add_argument(
        "--cache-dir",
        type=_folder,
        metavar="DIR",
        help="reference cache folder (default $XDG_CACHE_HOME/pdg/references or "
        "~/.cache/pdg/references); the records are the same with or without it",
    )
    p.add_argument("--no-cache", action="store_true", help="solve every reference afresh")
    p.add_argument(
        "--no-batch",
        action="store_true",
        help="fly the draws one by one (the scalar loop) instead of in batches",
    )
    p.add_argument(
        "--sitl",
        action="store_true",
        help="fly the draws through a pdg service process and a SITL fleet over signed "
        "zenoh (lockstep), and check each against the in-process flight; exit 1 if any differs",
    )
    p.add_argument(
        "--sitl-wave",
        type=_integer(1),
        default=200,
        metavar="N",
        help="SITL vehicles flown at once, at most 249 (200)",
    )
    p.add_argument(
        "--out",
        type=_folder,
        metavar="DIR",
        help="with --sitl: where the service's config, log, stats and the run's signing key "
        "go (default: a temporary folder, removed afterwards)",
    )
    _add_scenario(p, "base scenario")
    _add_quiet(p)

    from sim_vehicle.fault_sweep import SECTIONS as FAULT_SECTIONS

    p = sub.add_parser("faults", help="link-fault sweep: loss x latency, outages, restart")
    _add_case(p, (1,))
    _add_ics(p, (0, 5, 10, 15, 19))
    _add_scenario(p)
    _add_seed(p)
    _add_law(p)
    p.add_argument("--speed", type=_positive, default=1.0, help="realtime speed factor (1)")
    p.add_argument(
        "--sections",
        type=_names(tuple(FAULT_SECTIONS)),
        default=None,
        help=f"which: {','.join(FAULT_SECTIONS)} (default all)",
    )
    p.add_argument("--losses", type=_float_list, help="loss grid (0,0.1,0.2,0.3,0.5)")
    p.add_argument("--latencies-ms", type=_float_list, help="latency grid (0,50,100,200)")
    p.add_argument("--outages-s", type=_float_list, help="outage lengths (0.5,1,2,5)")
    p.add_argument("--restart-at-s", type=_non_negative, default=25.0, help="restart time (25)")
    _add_out(p, "out/faults")
    _add_json(p, "the report")
    _add_plots(p)
    p.add_argument("--no-fuel-ratio", action="store_true", help="skip the reference solves")

    p = sub.add_parser("tlog", help="decode a .tlog with the pdg dialect: text, CSV, plots")
    p.add_argument("file", type=Path, help="the .tlog (pdg vehicle's, MAVProxy's, ...)")
    p.add_argument(
        "--types",
        type=lambda v: frozenset(t.strip().upper() for t in v.split(",") if t.strip()),
        metavar="NAME,...",
        help="only these messages (e.g. LOCAL_POSITION_NED,PDG_MASS)",
    )
    p.add_argument("--csv", type=_folder, metavar="DIR", help="one CSV per message type")
    p.add_argument("--plots", type=_folder, metavar="DIR", help="trajectory and thrust PNGs")
    p.add_argument("--quiet", action="store_true", help="no text dump")

    p = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (hex) to FILE")
    p.add_argument("file", type=Path, help="key file to create (mode 0600; never overwritten)")

    p = sub.add_parser(
        "credentials",
        help="one identity per vehicle: keys, the service's keystore, zenoh logins, router ACL",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder to create")
    _add_case(p, (1,))
    _add_ics(p, None)
    _add_scenario(p)
    p.add_argument("--name", default="lander", help="vehicle name prefix, as pdg vehicle's")
    p.add_argument(
        "--vehicle", action="append", default=[], metavar="NAME", help="one more vehicle"
    )
    p.add_argument(
        "--router-listen",
        default="tcp/0.0.0.0:7447",
        metavar="ENDPOINT",
        help="where the router of router/router.json5 listens (tcp/0.0.0.0:7447)",
    )

    lab = sub.add_parser(
        "lab",
        help="benchmarks and experiments: " + ", ".join(LAB_COMMANDS),
        description="The lab: measurements of the product, built on its public entries.",
    )
    _build_lab(lab.add_subparsers(dest="lab_command", required=True, metavar="EXPERIMENT"))
    return parser


def _build_lab(sub: Any) -> None:
    from lab.bench import SECTIONS as BENCH_SECTIONS

    p = sub.add_parser(
        "bench", help="benchmarks: guidance, round trips, lockstep, campaign, capacity, faults"
    )
    p.add_argument(
        "--sections",
        type=_names(tuple(BENCH_SECTIONS)),
        default=(),
        help=f"which: {','.join(BENCH_SECTIONS)} (default all)",
    )
    p.add_argument("--quick", action="store_true", help="small samples (tests), noisy figures")
    p.add_argument("--steps", type=_integer(1), help="guidance steps per law (2000)")
    _add_out(p, "out/bench")
    _add_json(p, "the results (default OUT/bench.json)")
    p.add_argument("--fault-sweep", type=Path, metavar="FILE", help="a pdg faults JSON to report")

    p = sub.add_parser(
        "capacity", help="most replayed vehicles one service answers at 10 Hz, p99 < 20 ms"
    )
    p.add_argument("--max", dest="max_n", type=_integer(1), default=4000, help="largest N")
    p.add_argument("--start", dest="start_n", type=_integer(1), default=100, help="first N")
    p.add_argument("--window-s", type=_positive, default=10.0, help="measured seconds per N")
    p.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh", help="(zenoh)")
    _add_json(p, "every N tried")

    p = sub.add_parser(
        "floor", help="the transport's own cost: an echo on the service endpoint at N vehicles"
    )
    p.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh", help="(zenoh)")
    p.add_argument("--window-s", type=_positive, default=8.0, help="measured seconds per N")
    _add_json(p, "the rows")

    p = sub.add_parser("fuzz", help="hostile input against the service's and vehicle's decoders")
    p.add_argument("--count", type=_integer(1), default=100_000, help="inputs per decoder")
    _add_seed(p, "mutation")
    _add_json(p, "the report")

    p = sub.add_parser("flood", help="landers under a flood of garbage at the service's UDP port")
    p.add_argument("--case", type=_integer(1), default=1, help="case id (1)")
    _add_ics(p, (0, 5, 10, 15, 19))
    p.add_argument("--speed", type=_positive, default=1.0, help="realtime speed factor (1)")
    p.add_argument(
        "--rate", type=_positive, help="garbage datagrams/s (default: FACTOR x capacity)"
    )
    p.add_argument("--factor", type=_positive, default=3.0, help="rate over decode capacity (3)")
    p.add_argument("--senders", type=_integer(1), default=2, help="sender processes (2)")
    p.add_argument("--sources", type=_integer(1), default=256, help="source ports in all (256)")
    p.add_argument("--window-s", type=_positive, default=4.0, help="decode capacity window [s] (4)")
    _add_seed(p, "garbage")
    _add_json(p, "the report")

    for name, what in (
        ("compare", "comparison.md: every law against the fuel optimum"),
        ("reproduce", "reproduction.md: the paper's claims against what is measured"),
    ):
        p = sub.add_parser(name, help=f"write {what}")
        p.add_argument(
            "--out",
            type=_folder,
            required=True,
            metavar="DIR",
            help="folder for the page and its figures (e.g. docs to refresh the docs)",
        )
        _add_seed(p, "disturbance")

    from lab.families import DEFAULT_DRAWS, DEFAULT_SEEDS
    from lab.families import DEFAULT_LAWS as FAMILY_LAWS
    from lab.mismatch import CASES
    from lab.mismatch import DEFAULT_LAWS as MISMATCH_LAWS
    from service.guidance import LAWS

    p = sub.add_parser(
        "families",
        help="every law on every vehicle family, disturbance off and on: families.md",
        description="Fly a campaign per family, law, disturbance setting (off, on) and seed; "
        "write OUT/families.json, OUT/families.md and OUT/figures/.",
    )
    _add_lab_campaigns(p, FAMILY_LAWS, DEFAULT_DRAWS, DEFAULT_SEEDS, tuple(LAWS), "out/families")
    p = sub.add_parser(
        "mismatch",
        help="the laws against a plant they are not told about; adaptive against frozen",
        description="Fly every family under each case of the mismatch suite (a [truth]), "
        "disturbance on, critic and critic-cone adaptive and frozen; write OUT/mismatch.json, "
        "OUT/mismatch.md and OUT/figures/mismatch.png.",
    )
    _add_lab_campaigns(p, MISMATCH_LAWS, DEFAULT_DRAWS, DEFAULT_SEEDS, tuple(LAWS), "out/mismatch")
    p.add_argument(
        "--cases",
        type=_names(tuple(CASES)),
        default=tuple(CASES),
        metavar="NAME,...",
        help=f"which of the suite: {','.join(CASES)} (default all)",
    )


def _add_lab_campaigns(
    p: argparse.ArgumentParser,
    laws: tuple[str, ...],
    draws: int,
    seeds: tuple[int, ...],
    choices: tuple[str, ...],
    out: str,
) -> None:
    """The flags of a lab table built from campaigns (``families``, ``mismatch``)."""
    p.add_argument(
        "--scenarios",
        type=_paths,
        default=(),
        metavar="FILE,...",
        help="scenario TOMLs, one family each (default: every shipped scenario)",
    )
    p.add_argument(
        "--laws",
        type=_names(choices),
        default=laws,
        metavar="NAME,...",
        help=f"laws ({','.join(laws)})",
    )
    p.add_argument(
        "--draws", type=_integer(1), default=draws, metavar="N", help=f"draws per seed ({draws})"
    )
    p.add_argument(
        "--seeds",
        type=_seeds,
        default=seeds,
        metavar="S,...",
        help=f"seeds ({','.join(map(str, seeds))})",
    )
    p.add_argument(
        "--workers", type=_integer(1), metavar="N", help="worker processes (default: CPU count)"
    )
    p.add_argument(
        "--reference-nodes",
        type=_integer(2),
        metavar="N",
        help="SOCP intervals of the first solve (default 50; checked at 2x, refined at 500)",
    )
    p.add_argument(
        "--cache-dir",
        type=_folder,
        metavar="DIR",
        help="reference cache folder (default that of pdg campaign)",
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="solve the references afresh (still shared within the run)",
    )
    _add_out(p, out)
    _add_quiet(p)


# -- dispatch ------------------------------------------------------------------------------
def _fault_options(args: argparse.Namespace) -> dict[str, Any]:
    """``uplink_faults``/``downlink_faults`` from the fault flags (over ``--faults FILE``)."""
    from dataclasses import replace

    from pdg_errors import ConfigError
    from protocol.faults import LinkFaults, load_link_faults

    up, down = load_link_faults(args.faults) if args.faults is not None else (None, None)
    flags = {
        "bernoulli_loss": ("--loss", args.loss, 1.0),
        "delay_s": ("--latency-ms", args.latency_ms, 1e-3),
        "jitter_s": ("--jitter-ms", args.jitter_ms, 1e-3),
    }
    given = {k: value * scale for k, (_, value, scale) in flags.items() if value is not None}
    if given:
        try:
            up, down = (replace(f or LinkFaults(), **given) for f in (up, down))
        except ConfigError as err:
            raise ConfigError(flags[err.field][0], err.message) from None
    return {"uplink_faults": up, "downlink_faults": down}


def _link_options(args: argparse.Namespace) -> Any:
    """The link flags as :class:`~protocol.links.LinkOptions`; refuses (``signing_key``) when
    signing is on and no key is configured, before anything is opened."""
    from protocol.links import LinkOptions

    options = LinkOptions(
        transport=args.transport,
        zenoh_config=args.zenoh_config,
        zenoh_mode=args.zenoh_mode,
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        port=args.port,
        udp_service=args.udp_service,
        key_file=args.key_file,
        no_signing=args.insecure_no_signing,
        keystore=args.keystore,
        credentials=args.credentials,
        **(_fault_options(args) if hasattr(args, "loss") else {}),
    )
    if args.keystore is None and args.credentials is None and options.key() is None:
        logging.getLogger("pdg").warning(
            "MAVLink 2 signing is OFF (--insecure-no-signing): any sender on the link is believed"
        )
    return options


def _stop_event() -> threading.Event:
    from service.app import stop_on_signals

    stop = threading.Event()
    stop_on_signals(stop)
    return stop


def _simulate(args: argparse.Namespace) -> int:
    from sim_vehicle.simulate import SimulateConfig, run

    return run(
        SimulateConfig(
            law=args.law,
            cases=args.case,
            scenario_path=args.scenario,
            seed=args.seed,
            disturbance=not args.no_disturbance,
            law_params=args.law_params,
            json_path=args.json_path,
            plots_dir=args.plots,
            quiet=args.quiet,
            fuel_ratio=args.fuel_ratio,
        )
    )


def _demo(args: argparse.Namespace) -> int:
    from sim_vehicle.app import VehicleRunConfig
    from sim_vehicle.demo import DemoConfig, run

    return run(
        DemoConfig(
            cases=args.case,
            law=args.law,
            seed=args.seed,
            mode=args.mode,
            speed=args.speed,
            transport=args.transport,
            scenario_path=args.scenario,
            out_dir=args.out,
            plots_dir=args.plots,
            vehicle=VehicleRunConfig(ics=args.ics),
            **_fault_options(args),
        )
    )


def _service(args: argparse.Namespace) -> int:
    from service.app import ServiceRunConfig, run

    stats = run(ServiceRunConfig(args.config, _link_options(args), args.stats), _stop_event())
    print(json.dumps(stats.as_dict(), indent=1), file=sys.stderr)
    return 0


def _vehicle(args: argparse.Namespace) -> int:
    from sim_vehicle.app import VehicleRunConfig, per_case, run

    config = VehicleRunConfig(
        scenario_path=args.scenario,
        ics=args.ics,
        seed=args.seed,
        mode=args.mode,
        speed=args.speed,
        lockstep_timeout_s=args.lockstep_timeout,
        start_timeout_s=args.start_timeout,
        hold_s=args.hold,
        name_prefix=args.name,
        out_dir=args.out,
        link=_link_options(args),
        gcs_udp=args.gcs_udp,
        gcs_linger_s=args.gcs_linger,
        site=None if args.site is None else _landing_site(args.scenario, args.site),
    )
    return run(per_case(config, args.case), _stop_event())


def _landing_site(scenario: Path | None, site: tuple[float, float, float]) -> Any:
    """``--site`` on the scenario's planet (its radius)."""
    from sim_vehicle.scenario import load_scenario
    from sim_vehicle.site import LandingSite

    radius = load_scenario(scenario).site.planet_radius_m
    return LandingSite(*site, planet_radius_m=radius)


def _tlog(args: argparse.Namespace) -> int:
    from sim_vehicle.tlog_report import TlogConfig, run

    return run(TlogConfig(args.file, args.types, not args.quiet, args.csv, args.plots))


def _reference(args: argparse.Namespace) -> int:
    from sim_vehicle.reference import ReferenceConfig, run

    return run(
        ReferenceConfig(
            cases=args.case,
            scenario_path=args.scenario,
            json_path=args.json_path,
            nodes=args.nodes,
            iterations=args.iterations,
            lower_bound=args.lower_bound,
            quiet=args.quiet,
        )
    )


def _campaign(args: argparse.Namespace) -> int:
    from sim_vehicle.campaign import REFERENCE_NODES, CampaignConfig, run
    from sim_vehicle.reference_cache import default_cache_dir

    return run(
        CampaignConfig(
            law=args.law,
            law_params=args.law_params,
            draws=args.draws,
            seed=args.seed,
            disturbance=not args.no_disturbance,
            workers=args.workers,
            json_path=args.json_path,
            plots_dir=args.plots,
            reference=not args.no_reference,
            reference_nodes=args.reference_nodes or REFERENCE_NODES,
            scenario_path=args.scenario,
            quiet=args.quiet,
            cache_dir=None if args.no_cache else (args.cache_dir or default_cache_dir()),
            batched=not args.no_batch,
            sitl=args.sitl,
            sitl_dir=args.out,
            sitl_wave=args.sitl_wave,
        )
    )


def _faults(args: argparse.Namespace) -> int:
    from sim_vehicle.fault_sweep import SweepConfig, run

    given = {
        "losses": args.losses,
        "latencies_ms": args.latencies_ms,
        "outage_durations_s": args.outages_s,
        "sections": args.sections,
    }
    sweep = SweepConfig(
        cases=args.case,
        ics=args.ics,
        seed=args.seed,
        law=args.law,
        speed=args.speed,
        restart_at_s=args.restart_at_s,
        scenario_path=args.scenario,
        out_dir=args.out,
        plots_dir=args.plots,
        fuel_ratio=not args.no_fuel_ratio,
        **{k: v for k, v in given.items() if v is not None},
    )
    return run(sweep, args.json_path)


def _credentials(args: argparse.Namespace) -> int:
    from sim_vehicle.fleet_credentials import CredentialsConfig, run

    return run(
        CredentialsConfig(
            out=args.out,
            scenario_path=args.scenario,
            case_ids=args.case,
            ics=args.ics,
            name_prefix=args.name,
            names=tuple(args.vehicle),
            router_listen=args.router_listen,
        )
    )


def _keygen(args: argparse.Namespace) -> int:
    from protocol.keyfile import run

    return run(args.file)


def _bench(args: argparse.Namespace) -> int:
    from lab.bench import BenchConfig, run

    return run(
        BenchConfig(
            sections=args.sections,
            quick=args.quick,
            steps=args.steps,
            out_dir=args.out,
            json_path=args.json_path,
            fault_sweep=args.fault_sweep,
        )
    )


def _capacity(args: argparse.Namespace) -> int:
    from lab.capacity import CapacityConfig, run

    return run(
        CapacityConfig(
            max_n=args.max_n,
            start_n=args.start_n,
            window_s=args.window_s,
            transport=args.transport,
            json_path=args.json_path,
        )
    )


def _floor(args: argparse.Namespace) -> int:
    from lab.transport_floor import FloorConfig, run

    return run(args.transport, FloorConfig(window_s=args.window_s), args.json_path)


def _fuzz(args: argparse.Namespace) -> int:
    from lab.fuzz import FuzzConfig, run

    return run(FuzzConfig(count=args.count, seed=args.seed, json_path=args.json_path))


def _flood(args: argparse.Namespace) -> int:
    from lab.flood import FloodConfig, run

    return run(
        FloodConfig(
            case_id=args.case,
            ics=args.ics,
            speed=args.speed,
            rate=args.rate,
            factor=args.factor,
            senders=args.senders,
            sources=args.sources,
            capacity_window_s=args.window_s,
            seed=args.seed,
            json_path=args.json_path,
        )
    )


def _compare(args: argparse.Namespace) -> int:
    from lab.compare import CompareConfig, run

    return run(CompareConfig(out_dir=args.out, seed=args.seed))


def _reproduce(args: argparse.Namespace) -> int:
    from lab.reproduce import ReproduceConfig, run

    return run(ReproduceConfig(out_dir=args.out, seed=args.seed))


def _campaign_settings(args: argparse.Namespace) -> Any:
    from lab.families import CampaignSettings
    from sim_vehicle.campaign import REFERENCE_NODES
    from sim_vehicle.reference_cache import default_cache_dir

    return CampaignSettings(
        draws=args.draws,
        seeds=args.seeds,
        workers=args.workers,
        cache_dir=None if args.no_cache else (args.cache_dir or default_cache_dir()),
        reference_nodes=args.reference_nodes or REFERENCE_NODES,
        quiet=args.quiet,
    )


def _families(args: argparse.Namespace) -> int:
    from lab.families import FamiliesConfig, run

    return run(
        FamiliesConfig(
            out_dir=args.out,
            scenarios=args.scenarios,
            laws=args.laws,
            settings=_campaign_settings(args),
        )
    )


def _mismatch(args: argparse.Namespace) -> int:
    from lab.mismatch import MismatchConfig, run

    return run(
        MismatchConfig(
            out_dir=args.out,
            scenarios=args.scenarios,
            laws=args.laws,
            cases=args.cases,
            settings=_campaign_settings(args),
        )
    )


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "simulate": _simulate,
    "demo": _demo,
    "service": _service,
    "vehicle": _vehicle,
    "reference": _reference,
    "campaign": _campaign,
    "faults": _faults,
    "keygen": _keygen,
    "credentials": _credentials,
    "tlog": _tlog,
    "bench": _bench,
    "capacity": _capacity,
    "floor": _floor,
    "fuzz": _fuzz,
    "flood": _flood,
    "compare": _compare,
    "reproduce": _reproduce,
    "families": _families,
    "mismatch": _mismatch,
}


def _tune_interpreter() -> None:
    """For loops paced by the wall clock: zenoh delivers each sample on its own thread, which
    must take the GIL, and the default 5 ms switch interval would add up to 5 ms per frame
    under load; a full collection of the start-up heap (numpy, zenoh, the generated dialect)
    stalls the loop for tens of ms, so start-up's objects are frozen out of the collector and
    the young generation is collected less often."""
    sys.setswitchinterval(2e-4)
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)


def _log_to(args: argparse.Namespace, name: str) -> None:
    """Warnings on the terminal (everything with -v; the long-lived service logs INFO, its
    stderr being its log); INFO and up also into ``OUT/pdg.log`` for :data:`LOGGED_TO_OUT`."""
    console = logging.INFO if name == "service" else logging.WARNING
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else console,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    out = getattr(args, "out", None)
    if name in LOGGED_TO_OUT and isinstance(out, Path):
        out.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(out / "pdg.log")
        handler.setLevel(logging.DEBUG if args.verbose else logging.INFO)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root = logging.getLogger()
        root.addHandler(handler)
        root.setLevel(min(root.level, handler.level))
        for h in root.handlers[:-1]:
            h.setLevel(logging.DEBUG if args.verbose else console)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    name = args.lab_command if args.command == "lab" else args.command
    if name in REALTIME_COMMANDS:
        _tune_interpreter()
    label = f"pdg lab {name}" if args.command == "lab" else f"pdg {name}"
    try:
        _log_to(args, name)
        return COMMANDS[name](args)
    except PdgError as err:
        print(f"{label}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f" {err.filename}" if err.filename else ""
        print(f"{label}: error:{where} {err.strerror or err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
