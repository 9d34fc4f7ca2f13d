"""The ``pdg`` command line. Argument parsing lives here; each command calls a plain ``run``."""

from __future__ import annotations

import argparse
import gc
import json
import logging
import sys
from pathlib import Path

from pdg.errors import PdgError
from sim_vehicle import outcome

LANDED_HELP = (
    "'landed' means: never below zf - "
    f"{outcome.FLOOR_TOLERANCE_M} m before tf; at tf ||r - r*|| <= {outcome.MISS_TOLERANCE_M} m "
    f"and ||v|| <= {outcome.SPEED_TOLERANCE_M_S} m/s; glide-slope margin tan(theta)(rz - zf) - "
    f"|rx| >= -{outcome.CONE_TOLERANCE_M} m at every sample; every commanded thrust inside the "
    "box. 'crashed' means ground contact (rz <= 0). An axis is saturated in a sample when "
    f"|F| >= {outcome.SATURATION_FRACTION:.0%} of its limit."
)


def _cases(value: str) -> tuple[int, ...] | None:
    if value == "all":
        return None
    try:
        return (int(value),)
    except ValueError:
        raise argparse.ArgumentTypeError("use a case id (1, 2, 3) or 'all'") from None


def _law_params(value: str) -> dict[str, object]:
    try:
        params = json.loads(value)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON: {err}") from None
    if not isinstance(params, dict):
        raise argparse.ArgumentTypeError("must be a JSON object")
    return params


def _positive_int(value: str) -> int:  # used by ``reference``
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError("must be an integer") from None
    if number < 2:
        raise argparse.ArgumentTypeError("must be >= 2")
    return number


def _float_list(value: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("use comma-separated numbers, e.g. 0,0.1,0.5") from None


def _int_list(value: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("use comma-separated integers, e.g. 0,5,10") from None


def _sections(value: str) -> tuple[str, ...]:
    from pdg.fault_sweep import SECTIONS

    names = tuple(value.split(","))
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown {unknown}; choose from {list(SECTIONS)}")
    return names


def _add_simulation_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", type=_cases, default=None, help="1, 2, 3 or all (default all)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the paper's)")
    p.add_argument("--seed", type=int, default=0, help="disturbance seed (default 0)")


def _host_port(value: str) -> tuple[str, int]:
    host, _, port = value.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise argparse.ArgumentTypeError("use HOST:PORT") from None


def _add_link_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link (default: zenoh peer mode on loopback, no router)")
    g.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh")
    g.add_argument("--zenoh-config", type=Path, help="a zenoh JSON5 configuration file")
    g.add_argument("--zenoh-mode", choices=("peer", "client", "router"), default="peer")
    g.add_argument("--listen", action="append", default=[], help="zenoh endpoint, repeatable")
    g.add_argument("--connect", action="append", default=[], help="zenoh endpoint, repeatable")
    g.add_argument("--port", type=int, default=7448, help="embedded loopback port (7448)")
    g.add_argument("--udp-service", type=_host_port, default=("127.0.0.1", 14600))
    g.add_argument(
        "--key-file", type=Path, help="MAVLink 2 signing key (hex, see keygen); or PDG_MAVLINK_KEY"
    )
    g.add_argument(
        "--insecure-no-signing",
        action="store_true",
        help="run the link unsigned (signing is on by default and needs a key)",
    )


def _add_fault_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults (seeded by --seed; default: none)")
    g.add_argument("--loss", type=float, metavar="P", help="frame loss probability, both ways")
    g.add_argument("--latency-ms", type=float, metavar="X", help="one-way delay, both ways")
    g.add_argument("--jitter-ms", type=float, metavar="Y", help="uniform +-jitter on the delay")
    g.add_argument(
        "--faults",
        type=Path,
        metavar="FILE",
        help="TOML with [faults.uplink] / [faults.downlink]; the flags above override it",
    )


def _fault_options(args: argparse.Namespace) -> dict[str, object]:
    """``uplink_faults``/``downlink_faults`` for :class:`LinkOptions` from the fault flags."""
    from dataclasses import replace

    from pdg.errors import ConfigError
    from protocol.faults import LinkFaults, load_link_faults

    path = getattr(args, "faults", None)
    up, down = load_link_faults(path) if path is not None else (None, None)
    flags = {
        "bernoulli_loss": ("--loss", getattr(args, "loss", None), 1.0),
        "delay_s": ("--latency-ms", getattr(args, "latency_ms", None), 1e-3),
        "jitter_s": ("--jitter-ms", getattr(args, "jitter_ms", None), 1e-3),
    }
    given = {k: value * scale for k, (_, value, scale) in flags.items() if value is not None}
    if given:
        try:
            up, down = (replace(f or LinkFaults(), **given) for f in (up, down))
        except ConfigError as err:
            raise ConfigError(flags[err.field][0], str(err).split(": ", 1)[-1]) from None
    return {"uplink_faults": up, "downlink_faults": down}


def _link_options(args: argparse.Namespace) -> object:
    """The link flags as :class:`LinkOptions`; refuses (``signing_key``) when signing is on and
    no key is configured, before anything is opened."""
    from pdg.links import LinkOptions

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
        **_fault_options(args),  # type: ignore[arg-type]
    )
    if options.key() is None:
        logging.getLogger("pdg").warning(
            "MAVLink 2 signing is OFF (--insecure-no-signing): any sender on the link is believed"
        )
    return options


def _add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", type=int, default=1, help="case id (default 1)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the paper's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--speed", type=float, default=1.0, help="realtime speed factor")
    p.add_argument("--out", type=Path, help="output folder")


def build_parser() -> argparse.ArgumentParser:
    from service.guidance import DEFAULT_LAW, LAWS

    parser = argparse.ArgumentParser(prog="pdg", description="Mars powered-descent guidance")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "simulate",
        help="closed loop in-process, no network",
        description="Fly the scenario's initial conditions in-process. " + LANDED_HELP,
    )
    _add_simulation_args(p)
    p.add_argument("--law", default=DEFAULT_LAW, choices=sorted(LAWS), help="guidance law")
    p.add_argument("--law-params", type=_law_params, default={}, help="JSON overrides")
    p.add_argument("--no-disturbance", action="store_true", help="turn the disturbance off")
    p.add_argument("--json", dest="json_path", help="write records to FILE, or - for stdout")
    p.add_argument("--plots", type=Path, help="write the figure set as PNG into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument(
        "--fuel-ratio",
        action="store_true",
        help="add fuel / fuel-optimal fuel per IC (solves the reference; needs pdg[convex])",
    )

    p = sub.add_parser("service", help="the guidance service (long-lived)")
    p.add_argument("--config", type=Path, help="service TOML: which law flies which vehicle")
    p.add_argument("--stats", type=Path, help="write counters as JSON here on exit")
    _add_link_args(p)

    p = sub.add_parser("vehicle", help="SITL landers, one per IC, as threads of one process")
    _add_vehicle_args(p)
    p.add_argument("--ic", default="all", help="IC index, comma list, or all")
    p.add_argument("--name", default="lander", help="vehicle name prefix")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, help="seconds per setpoint")
    p.add_argument("--hold", type=float, default=0.5, help="failsafe hold time [s]")
    p.add_argument("--start-timeout", type=float, default=30.0, help="wait for the service [s]")
    p.add_argument(
        "--gcs-udp",
        type=_host_port,
        metavar="HOST:PORT",
        help="stream telemetry to a ground tool (MAVProxy, QGC, MAVSDK): IC i to PORT + i",
    )
    _add_link_args(p)
    _add_fault_args(p)

    p = sub.add_parser("demo", help="service + one vehicle per IC over zenoh, no set-up needed")
    _add_vehicle_args(p)
    p.add_argument("--law", default=DEFAULT_LAW, choices=sorted(LAWS))
    p.add_argument("--transport", choices=("zenoh", "udp"), default="zenoh")
    p.add_argument("--no-plots", action="store_true")
    _add_fault_args(p)

    p = sub.add_parser("faults", help="link-fault sweep: loss x latency, outages, restart")
    p.add_argument("--case", type=int, default=1, help="case id (default 1)")
    p.add_argument("--ics", type=_int_list, default=(0, 5, 10, 15, 19), help="e.g. 0,5,10")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--law", default=DEFAULT_LAW, choices=sorted(LAWS))
    p.add_argument("--speed", type=float, default=1.0, help="realtime speed factor")
    p.add_argument("--sections", type=_sections, default=None, help="grid,outages,restart")
    p.add_argument("--losses", type=_float_list, default=None, help="default 0,0.1,0.2,0.3,0.5")
    p.add_argument("--latencies-ms", type=_float_list, default=None, help="default 0,50,100,200")
    p.add_argument("--outages-s", type=_float_list, default=None, help="default 0.5,1,2,5")
    p.add_argument("--restart-at-s", type=float, default=25.0)
    p.add_argument("--out", type=Path, default=Path("out/faults"))
    p.add_argument("--json", type=Path, help="write the report here too")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-fuel-ratio", action="store_true", help="skip the reference solves")

    p = sub.add_parser("fuzz", help="hostile input against the service's and vehicle's decoders")
    p.add_argument("--count", type=int, default=100_000, help="hostile inputs per decoder")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, help="write the report here too")

    p = sub.add_parser("compare", help="write docs/comparison.md: every law vs the fuel optimum")
    p.add_argument("--out", type=Path, default=Path("docs"), help="docs folder (default docs)")
    p.add_argument("--seed", type=int, default=0)

    p = sub.add_parser("reproduce", help="write docs/reproduction.md: paper claims vs measured")
    p.add_argument("--out", type=Path, default=Path("docs"), help="docs folder (default docs)")
    p.add_argument("--seed", type=int, default=0)

    # --- reference: fuel-optimal SOCP per IC (needs the convex extra) ---
    p = sub.add_parser(
        "reference",
        help="fuel-optimal reference per IC (convex SOCP, disturbance off)",
        description="Solve the fuel-optimal descent for each IC by lossless convexification "
        "(cvxpy + Clarabel) and re-fly its thrust open loop with the disturbance off.",
    )
    p.add_argument("--case", type=_cases, default=None, help="1, 2, 3 or all (default all)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the paper's)")
    p.add_argument("--json", dest="json_path", help="write records to FILE, or - for stdout")
    p.add_argument("--nodes", type=_positive_int, help="SOCP intervals (default tf / dt)")
    p.add_argument("--iterations", type=_positive_int, default=3, help="box linearisations")
    p.add_argument("--lower-bound", action="store_true", help="also solve the certified bound")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    # --- end reference ---

    # --- campaign: Monte Carlo over dispersed ICs, vehicles and disturbances ---
    p = sub.add_parser(
        "campaign",
        help="Monte Carlo campaign over dispersed descents, in parallel",
        description="Fly one law over randomly dispersed initial states, vehicles and "
        "disturbances (sim_vehicle.dispersion); draws whose fuel-optimal reference is "
        "infeasible are excluded from the landed rate. " + LANDED_HELP,
    )
    p.add_argument("--law", default=DEFAULT_LAW, choices=sorted(LAWS), help="guidance law")
    p.add_argument("--draws", type=int, default=1000, help="number of draws (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--workers", type=int, help="worker processes (default: CPU count)")
    p.add_argument("--json", dest="json_path", help="write summary+records to FILE, or -")
    p.add_argument("--plots", type=Path, help="write histograms and a scatter as PNG into DIR")
    p.add_argument("--no-reference", action="store_true", help="skip the fuel-optimal SOCP")
    p.add_argument(
        "--reference-nodes",
        type=_positive_int,
        help="SOCP intervals of the first solve (default 50; checked at 2x, refined at 500)",
    )
    p.add_argument("--scenario", type=Path, help="base scenario TOML (default: the paper's)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    # --- end campaign ---

    p = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (hex) to FILE")
    p.add_argument("file", type=Path, help="key file to create (mode 0600; never overwritten)")

    p = sub.add_parser(
        "capacity",
        help="fleet capacity: most replayed vehicles one service answers at 10 Hz, p99 < 20 ms",
    )
    p.add_argument("--max", dest="max_n", type=int, default=4000, help="largest N to try")
    p.add_argument("--start", dest="start_n", type=int, default=100, help="first N (doubled)")
    p.add_argument("--window-s", type=float, default=10.0, help="measured seconds per N")
    p.add_argument(
        "--transport",
        choices=("zenoh", "udp"),
        default="zenoh",
        help="zenoh (embedded peer, a publisher per vehicle) or UDP (a socket per vehicle)",
    )
    p.add_argument(
        "--floor",
        action="store_true",
        help="instead: the transport's own cost, an echo on the service endpoint at N = 250, "
        "500, 1000",
    )
    p.add_argument("--json", dest="json_path", type=Path, help="write every N tried here")

    p = sub.add_parser(
        "bench",
        help="benchmarks: guidance, round trips, lockstep, campaign; JSON and a markdown report",
    )
    p.add_argument(
        "--only",
        default="",
        metavar="A,B",
        help="sections to run: guidance, roundtrip, lockstep, campaign, capacity, faults "
        "(default all)",
    )
    p.add_argument("--quick", action="store_true", help="small samples (tests), noisy figures")
    p.add_argument("--steps", type=int, help="guidance steps per law (default 2000)")
    p.add_argument(
        "--json",
        dest="json_path",
        default="out/bench/bench.json",
        help="write results to FILE, or - for stdout (default out/bench/bench.json)",
    )
    p.add_argument(
        "--markdown",
        type=Path,
        default=Path("out/bench/bench.md"),
        help="write the report to FILE (default out/bench/bench.md)",
    )
    p.add_argument("--fault-sweep", type=Path, metavar="FILE", help="a pdg faults JSON to report")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # zenoh delivers each sample on its own thread, which must take the GIL: the default 5 ms
    # switch interval would add up to 5 ms of latency per frame under load.
    sys.setswitchinterval(2e-4)
    # A full collection of the start-up heap (numpy, zenoh, the generated dialect) stalls the
    # loop for tens of ms, which at speed 10 is several control samples: keep what start-up
    # made out of the collector and collect the young generation less often.
    gc.freeze()
    gc.set_threshold(50_000, 20, 100)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO)
    try:
        if args.command == "simulate":
            from pdg.simulate import SimulateConfig, run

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
        if args.command == "service":
            from pdg.service_cmd import ServiceRunConfig
            from pdg.service_cmd import run as run_service

            return run_service(
                ServiceRunConfig(args.config, _link_options(args), args.stats)  # type: ignore[arg-type]
            )
        if args.command == "vehicle":
            from pdg.vehicle_cmd import VehicleRunConfig
            from pdg.vehicle_cmd import run as run_vehicle

            ics = None if args.ic == "all" else tuple(int(i) for i in args.ic.split(","))
            return run_vehicle(
                VehicleRunConfig(
                    scenario_path=args.scenario,
                    case_id=args.case,
                    ics=ics,
                    seed=args.seed,
                    mode=args.mode,
                    speed=args.speed,
                    lockstep_timeout_s=args.lockstep_timeout,
                    start_timeout_s=args.start_timeout,
                    hold_s=args.hold,
                    name_prefix=args.name,
                    out_dir=args.out or Path("out/vehicle"),
                    link=_link_options(args),  # type: ignore[arg-type]
                    gcs_udp=args.gcs_udp,
                )
            )
        if args.command == "demo":
            from pdg.demo import DemoConfig
            from pdg.demo import run as run_demo

            return run_demo(
                DemoConfig(
                    case_id=args.case,
                    law=args.law,
                    seed=args.seed,
                    mode=args.mode,
                    speed=args.speed,
                    transport=args.transport,
                    scenario_path=args.scenario,
                    out_dir=args.out or Path("out/demo"),
                    plots=not args.no_plots,
                    **_fault_options(args),  # type: ignore[arg-type]
                )
            )
        if args.command == "faults":
            from pdg.fault_sweep import SweepConfig
            from pdg.fault_sweep import run as run_faults

            given = {
                "losses": args.losses,
                "latencies_ms": args.latencies_ms,
                "outage_durations_s": args.outages_s,
                "sections": args.sections,
            }
            sweep = SweepConfig(
                case_id=args.case,
                ics=args.ics,
                seed=args.seed,
                law=args.law,
                speed=args.speed,
                restart_at_s=args.restart_at_s,
                out_dir=args.out,
                plots=not args.no_plots,
                fuel_ratio=not args.no_fuel_ratio,
                **{k: v for k, v in given.items() if v is not None},
            )
            return run_faults(sweep, args.json)
        if args.command == "fuzz":
            from pdg.fuzz import FuzzConfig
            from pdg.fuzz import run as run_fuzz

            return run_fuzz(FuzzConfig(count=args.count, seed=args.seed, json_path=args.json))
        if args.command == "compare":
            from pdg.compare import CompareConfig
            from pdg.compare import run as run_compare

            return run_compare(CompareConfig(out_dir=args.out, seed=args.seed))
        if args.command == "reproduce":
            from pdg.reproduce import ReproduceConfig
            from pdg.reproduce import run as run_reproduce

            return run_reproduce(ReproduceConfig(out_dir=args.out, seed=args.seed))
        # --- reference ---
        if args.command == "reference":
            from pdg.reference import ReferenceConfig
            from pdg.reference import run as run_reference

            return run_reference(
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
        # --- end reference ---
        # --- campaign ---
        if args.command == "campaign":
            from pdg.campaign import REFERENCE_NODES, CampaignConfig
            from pdg.campaign import run as run_campaign

            return run_campaign(
                CampaignConfig(
                    law=args.law,
                    draws=args.draws,
                    seed=args.seed,
                    workers=args.workers,
                    json_path=args.json_path,
                    plots_dir=args.plots,
                    reference=not args.no_reference,
                    reference_nodes=args.reference_nodes or REFERENCE_NODES,
                    scenario_path=args.scenario,
                    quiet=args.quiet,
                )
            )
        # --- end campaign ---
        if args.command == "keygen":
            from pdg.keygen import run as run_keygen

            return run_keygen(args.file)
        if args.command == "capacity" and args.floor:
            from pdg.transport_floor import FloorConfig
            from pdg.transport_floor import run as run_floor

            return run_floor(args.transport, FloorConfig(window_s=args.window_s), args.json_path)
        if args.command == "capacity":
            from pdg.capacity import CapacityConfig
            from pdg.capacity import run as run_capacity

            return run_capacity(
                CapacityConfig(
                    max_n=args.max_n,
                    start_n=args.start_n,
                    window_s=args.window_s,
                    transport=args.transport,
                    json_path=args.json_path,
                )
            )
        if args.command == "bench":
            from pdg.bench import BenchConfig
            from pdg.bench import run as run_bench

            return run_bench(
                BenchConfig(
                    sections=tuple(name for name in args.only.split(",") if name),
                    quick=args.quick,
                    steps=args.steps,
                    json_path=args.json_path,
                    markdown_path=args.markdown,
                    fault_sweep=args.fault_sweep,
                )
            )
    except PdgError as err:
        print(f"pdg {args.command}: error: {err}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
