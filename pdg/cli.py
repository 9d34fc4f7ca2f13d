"""The ``pdg`` command line. Argument parsing lives here; each command calls a plain ``run``."""

from __future__ import annotations

import argparse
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


def _add_simulation_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--case", type=_cases, default=None, help="1, 2, 3 or all (default all)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (default: the paper's)")
    p.add_argument("--seed", type=int, default=0, help="disturbance seed (default 0)")


def build_parser() -> argparse.ArgumentParser:
    from service.guidance import LAWS

    parser = argparse.ArgumentParser(prog="pdg", description="Mars powered-descent guidance")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "simulate",
        help="closed loop in-process, no network",
        description="Fly the scenario's initial conditions in-process. " + LANDED_HELP,
    )
    _add_simulation_args(p)
    p.add_argument("--law", default="critic", choices=sorted(LAWS), help="guidance law")
    p.add_argument("--law-params", type=_law_params, default={}, help="JSON overrides")
    p.add_argument("--no-disturbance", action="store_true", help="turn the disturbance off")
    p.add_argument("--json", dest="json_path", help="write records to FILE, or - for stdout")
    p.add_argument("--plots", type=Path, help="write the figure set as PNG into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")

    p = sub.add_parser("reproduce", help="write docs/reproduction.md: paper claims vs measured")
    p.add_argument("--out", type=Path, default=Path("docs"), help="docs folder (default docs)")
    p.add_argument("--seed", type=int, default=0)

    p = sub.add_parser("bench", help="benchmarks: guidance microseconds per step per law")
    p.add_argument("--steps", type=int, default=2000, help="guidance steps per law")
    p.add_argument("--json", dest="json_path", help="write results to FILE, or - for stdout")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
                )
            )
        if args.command == "reproduce":
            from pdg.reproduce import ReproduceConfig
            from pdg.reproduce import run as run_reproduce

            return run_reproduce(ReproduceConfig(out_dir=args.out, seed=args.seed))
        if args.command == "bench":
            from pdg.bench import BenchConfig
            from pdg.bench import run as run_bench

            return run_bench(BenchConfig(steps=args.steps, json_path=args.json_path))
    except PdgError as err:
        print(f"pdg {args.command}: error: {err}", file=sys.stderr)
        return 2
    except TypeError as err:  # bad --law-params keys reach the law's constructor
        print(f"pdg {args.command}: error: {err}", file=sys.stderr)
        return 2
    return 2


if __name__ == "__main__":
    sys.exit(main())
