"""Per-IC result records (machine-readable) and the per-case summary table."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from sim_vehicle.closed_loop import EpisodeResult
from sim_vehicle.scenario import InitialState

Record = dict[str, Any]


def make_record(
    case_id: int, ic_index: int, law: str, seed: int, initial: InitialState, result: EpisodeResult
) -> Record:
    return {
        "case": case_id,
        "ic": ic_index,
        "law": law,
        "seed": seed,
        "rx0_m": initial.rx_m,
        "rz0_m": initial.rz_m,
        "vx0_m_s": initial.vx_m_s,
        "vz0_m_s": initial.vz_m_s,
        **result.outcome.as_dict(),
        "wall_s": result.wall_s,
    }


def _span(values: Sequence[float], fmt: str) -> str:
    return f"{min(values):{fmt}}-{max(values):{fmt}}" if values else "-"


def case_summary(records: Sequence[Record]) -> dict[str, Any]:
    n = len(records)
    return {
        "n": n,
        "landed": sum(r["landed"] for r in records),
        "precise": sum(r["precise"] for r in records),
        "crashed": sum(r["crashed"] for r in records),
        "cone_violations": sum(r["cone_violated"] for r in records),
        "max_miss_m": max(r["miss_m"] for r in records),
        "max_speed_m_s": max(r["touchdown_speed_m_s"] for r in records),
        "min_cone_margin_m": min(r["min_glide_slope_margin_m"] for r in records),
        "fuel_min_kg": min(r["fuel_kg"] for r in records),
        "fuel_max_kg": max(r["fuel_kg"] for r in records),
    }


def format_case_table(case_id: int, name: str, records: Sequence[Record]) -> str:
    """One table per case: a row per IC and a summary line."""
    head = (
        f"{'ic':>3} {'rx0':>7} {'rz0':>7} {'vx0':>6} {'landed':>6} {'crash':>5} "
        f"{'miss_m':>9} {'|v|_m_s':>8} {'fuel_kg':>8} {'cone_min_m':>10} {'Fx_sat_s':>8} "
        f"{'Fz_sat_s':>8}" + (f" {'fuel/opt':>8}" if "fuel_ratio" in records[0] else "")
    )
    lines = [f"case {case_id}: {name}  (law {records[0]['law']}, seed {records[0]['seed']})", head]
    for r in records:
        lines.append(
            f"{r['ic']:>3} {r['rx0_m']:>7.0f} {r['rz0_m']:>7.0f} {r['vx0_m_s']:>6.0f} "
            f"{'yes' if r['landed'] else 'no':>6} {'yes' if r['crashed'] else 'no':>5} "
            f"{r['miss_m']:>9.4f} {r['touchdown_speed_m_s']:>8.3f} {r['fuel_kg']:>8.0f} "
            f"{r['min_glide_slope_margin_m']:>10.1f} {r['fx_saturated_s']:>8.1f} "
            f"{r['fz_saturated_s']:>8.1f}"
            + (f" {r['fuel_ratio']:>8.3f}" if "fuel_ratio" in r else "")
        )
    s = case_summary(records)
    lines.append(
        f"landed {s['landed']}/{s['n']}, precise {s['precise']}/{s['n']}, crashed {s['crashed']}, "
        f"cone violations "
        f"{s['cone_violations']}, max miss {s['max_miss_m']:.4f} m, max |v_f| "
        f"{s['max_speed_m_s']:.3f} m/s, fuel {_span([r['fuel_kg'] for r in records], '.0f')} kg"
    )
    return "\n".join(lines)


def by_case(records: Iterable[Record]) -> dict[int, list[Record]]:
    out: dict[int, list[Record]] = {}
    for r in records:
        out.setdefault(r["case"], []).append(r)
    return out
