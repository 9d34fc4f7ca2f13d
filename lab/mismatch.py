"""``pdg lab mismatch``: every law against a plant it is not told about, and the critic's
adaptation against its frozen self.

The suite (:data:`SUITE`, data alone) is a list of ``[truth]`` tables
(:class:`~sim_vehicle.scenario.Truth`): thrust deficits, engine lags, a low Isp, constant
biases and one combined case, with a case without mismatch as the baseline. Each case is put on
each family (``dataclasses.replace(scenario, truth=...)``), and for each seed every law variant
flies one campaign (:func:`sim_vehicle.campaign.fly_campaign`) with the family's disturbance
on, all on the same draws: ``critic`` and ``critic-cone`` fly twice, adaptive
(``{"adapt": true}``) and frozen at W(0) (``{"adapt": false}``).

The references are certified for the vehicle as announced (the truth is unknown to them too),
so landings are counted over all draws and over the certified ones; crashes and cone violations
over all draws; the fuel ratio's median over the certified draws the law landed.

Adaptive against frozen, per case and family and over all families: the landed difference
(adaptive minus frozen, all draws), the median over the draws both landed of the per-draw fuel
difference (adaptive - frozen) / frozen in %, and the :func:`verdict`.

Writes ``OUT/mismatch.json``, ``OUT/mismatch.md`` (generated, never hand-edited) and
``OUT/figures/mismatch.png``.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from lab.families import (
    CampaignSettings,
    Family,
    Flight,
    Flyer,
    load_families,
    require_known,
)
from pdg_errors import ConfigError
from service.guidance import LAWS
from sim_vehicle.campaign import json_safe, summarise
from sim_vehicle.records import Record
from sim_vehicle.scenario import Scenario, Truth
from sim_vehicle.terminal_output import write_json

DEFAULT_LAWS = ("critic-cone", "critic", "zemzev-cone", "convex")
ADAPTIVE_LAWS = ("critic", "critic-cone")
"""The laws with an ``adapt`` parameter: each flies adaptive and frozen."""
FUEL_THRESHOLD_PCT = 1.0
"""Less fuel by at least this much (median per draw, %) is better, at equal landings."""
ALL_FAMILIES = "all"
"""The row of every family pooled."""

ADAPTIVE_BETTER = "adaptive better"
FROZEN_BETTER = "frozen better"
NO_DIFFERENCE = "no difference"


@dataclass(frozen=True)
class MismatchCase:
    """A mismatch: what the plant does that the announcement does not say.

    Every value is that of :class:`~sim_vehicle.scenario.Truth` but ``isp_factor``: the plant's
    Isp is that factor times the family's announced Isp (1: the announced one)."""

    name: str
    thrust_scale: float = 1.0
    thrust_lag_s: float = 0.0
    isp_factor: float = 1.0
    bias_x_m_s2: float = 0.0
    bias_z_m_s2: float = 0.0

    def truth(self, scenario: Scenario) -> Truth:
        """The case's truth for ``scenario``'s family (over the family's own ``[truth]``)."""
        base = scenario.truth or Truth()
        return replace(
            base,
            thrust_scale=self.thrust_scale,
            thrust_lag_s=self.thrust_lag_s,
            bias_x_m_s2=self.bias_x_m_s2,
            bias_z_m_s2=self.bias_z_m_s2,
            isp_s=base.isp_s
            if self.isp_factor == 1.0
            else self.isp_factor * scenario.vehicle.isp_s,
        )

    def describe(self) -> str:
        """The case in words, e.g. ``thrust x0.9, lag 0.2 s``."""
        parts = []
        if self.thrust_scale != 1.0:
            parts.append(f"thrust x{self.thrust_scale:g}")
        if self.thrust_lag_s:
            parts.append(f"lag {self.thrust_lag_s:g} s")
        if self.isp_factor != 1.0:
            parts.append(f"Isp x{self.isp_factor:g}")
        if self.bias_x_m_s2:
            parts.append(f"bias x {self.bias_x_m_s2:+g} m/s^2")
        if self.bias_z_m_s2:
            parts.append(f"bias z {self.bias_z_m_s2:+g} m/s^2")
        return ", ".join(parts) or "no mismatch"


SUITE: tuple[MismatchCase, ...] = (
    MismatchCase("none"),
    MismatchCase("thrust-0.85", thrust_scale=0.85),
    MismatchCase("thrust-0.90", thrust_scale=0.90),
    MismatchCase("lag-0.1", thrust_lag_s=0.1),
    MismatchCase("lag-0.3", thrust_lag_s=0.3),
    MismatchCase("isp-0.9", isp_factor=0.9),
    MismatchCase("bias-z-down-0.3", bias_z_m_s2=-0.3),
    MismatchCase("bias-x-0.2", bias_x_m_s2=0.2),
    MismatchCase("combined", thrust_scale=0.9, thrust_lag_s=0.2, isp_factor=0.9, bias_z_m_s2=-0.2),
)
"""The mismatch suite; ``none`` is the baseline."""
CASES = {case.name: case for case in SUITE}


@dataclass(frozen=True)
class Variant:
    """A law as flown: an adaptive law adaptive or frozen (``adapt``), else None."""

    law: str
    adapt: bool | None = None

    @property
    def label(self) -> str:
        if self.adapt is None:
            return self.law
        return f"{self.law} {'adaptive' if self.adapt else 'frozen'}"

    @property
    def params(self) -> dict[str, Any]:
        return {} if self.adapt is None else {"adapt": self.adapt}


def variants(laws: Sequence[str]) -> list[Variant]:
    """Each law once, an adaptive law twice (adaptive, then frozen)."""
    out = []
    for law in laws:
        if law in ADAPTIVE_LAWS:
            out += [Variant(law, True), Variant(law, False)]
        else:
            out.append(Variant(law))
    return out


def verdict(
    adaptive_landed: int, frozen_landed: int, median_fuel_difference_pct: float | None
) -> str:
    """Adaptive against frozen: ``adaptive better`` if it landed more, or landed as many with
    a median per-draw fuel at least :data:`FUEL_THRESHOLD_PCT` % lower
    (``median_fuel_difference_pct`` <= -1; None: no draw both landed); ``frozen better`` the
    other way round; else ``no difference``."""
    if adaptive_landed != frozen_landed:
        return ADAPTIVE_BETTER if adaptive_landed > frozen_landed else FROZEN_BETTER
    if median_fuel_difference_pct is None:
        return NO_DIFFERENCE
    if median_fuel_difference_pct <= -FUEL_THRESHOLD_PCT:
        return ADAPTIVE_BETTER
    if median_fuel_difference_pct >= FUEL_THRESHOLD_PCT:
        return FROZEN_BETTER
    return NO_DIFFERENCE


@dataclass(frozen=True)
class MismatchConfig:
    out_dir: Path = Path("out/mismatch")
    scenarios: tuple[Path, ...] = ()
    """Scenario files, one family each; empty: every shipped scenario."""
    laws: tuple[str, ...] = DEFAULT_LAWS
    cases: tuple[str, ...] = tuple(CASES)
    """Names of :data:`SUITE`'s cases to fly."""
    settings: CampaignSettings = field(default_factory=CampaignSettings)

    def __post_init__(self) -> None:
        require_known("laws", self.laws, list(LAWS))
        require_known("cases", self.cases, list(CASES))


Key = tuple[str, str, str, int]
"""(case, family, variant label, seed)."""


@dataclass
class MismatchResult:
    families: list[Family]
    variants: list[Variant]
    records: dict[Key, list[Record]]
    wall_s: float = 0.0

    def pooled(self, case: str, family: str, label: str) -> list[Record]:
        """Every seed's records of one case, family (or :data:`ALL_FAMILIES`) and variant."""
        return [
            {**r, "family": f}
            for (c, f, v, _), records in self.records.items()
            if c == case and v == label and family in (f, ALL_FAMILIES)
            for r in records
        ]


def fly_mismatch(config: MismatchConfig, progress: TextIO | None = None) -> MismatchResult:
    """Fly every family, seed, case and law variant."""
    start = time.perf_counter()
    families = load_families(config.scenarios)
    if any(f.name == ALL_FAMILIES for f in families):
        raise ConfigError("scenarios", f"a family may not be named {ALL_FAMILIES!r}")
    flown = variants(config.laws)
    records: dict[Key, list[Record]] = {}
    with Flyer(config.settings, progress) as flyer:
        for family in families:
            for seed in config.settings.seeds:
                for name in config.cases:
                    case = CASES[name]
                    scenario = replace(family.scenario, truth=case.truth(family.scenario))
                    for v in flown:
                        label = f"{family.name} {name} {v.label} seed {seed}"
                        flight = Flight(
                            family.name, scenario, v.law, seed, True, v.params, label=label
                        )
                        records[(name, family.name, v.label, seed)] = flyer.fly(flight)
    return MismatchResult(families, flown, records, time.perf_counter() - start)


def case_row(records: Sequence[Record]) -> dict[str, Any]:
    """One variant on one case: landings over all draws and over certified ones, crashes and
    cone violations over all draws, the median fuel ratio over the certified draws landed."""
    certified = [r for r in records if r["feasible"]]
    ratios = [r["fuel_ratio"] for r in certified if r["landed"] and r["fuel_ratio"] is not None]
    return {
        "draws": len(records),
        "certified": len(certified),
        "landed": sum(bool(r["landed"]) for r in records),
        "landed_certified": sum(bool(r["landed"]) for r in certified),
        "crashed": sum(bool(r["crashed"]) for r in records),
        "cone_violated": sum(bool(r["cone_violated"]) for r in records),
        "fuel_ratio_p50": float(np.median(ratios)) if ratios else None,
    }


def compare(adaptive: Sequence[Record], frozen: Sequence[Record]) -> dict[str, Any]:
    """Adaptive against frozen on the same draws (matched by family, seed and draw)."""

    def key(r: Record) -> tuple[Any, ...]:
        return (r.get("family"), r["seed"], r["draw"])

    frozen_by = {key(r): r for r in frozen}
    differences = []
    for a in adaptive:
        f = frozen_by[key(a)]
        if a["landed"] and f["landed"]:
            differences.append(100.0 * (a["fuel_kg"] - f["fuel_kg"]) / f["fuel_kg"])
    landed_a = sum(bool(r["landed"]) for r in adaptive)
    landed_f = sum(bool(r["landed"]) for r in frozen)
    median = statistics.median(differences) if differences else None
    return {
        "draws": len(adaptive),
        "adaptive_landed": landed_a,
        "frozen_landed": landed_f,
        "landed_difference": landed_a - landed_f,
        "both_landed": len(differences),
        "median_fuel_difference_pct": median,
        "verdict": verdict(landed_a, landed_f, median),
    }


def mismatch_document(config: MismatchConfig, result: MismatchResult) -> dict[str, Any]:
    """What ``mismatch.json`` holds."""
    groups = [f.name for f in result.families] + [ALL_FAMILIES]
    campaigns = [
        {"case": c, "family": f, "variant": v, **summarise(records)}
        for (c, f, v, _), records in result.records.items()
    ]
    rows = []
    comparisons = []
    for case in config.cases:
        for family in groups:
            for v in result.variants:
                row = case_row(result.pooled(case, family, v.label))
                rows.append({"case": case, "family": family, "variant": v.label, **row})
            for law in config.laws:
                if law in ADAPTIVE_LAWS:
                    adaptive = result.pooled(case, family, Variant(law, True).label)
                    frozen = result.pooled(case, family, Variant(law, False).label)
                    comparison = compare(adaptive, frozen)
                    comparisons.append({"case": case, "family": family, "law": law, **comparison})
    return {
        "settings": {
            "scenarios": [f.source for f in result.families],
            "families": [f.name for f in result.families],
            "laws": list(config.laws),
            "variants": [
                {"label": v.label, "law": v.law, "params": v.params} for v in result.variants
            ],
            "disturbance": "on",
            **config.settings.as_dict(),
            "fuel_threshold_pct": FUEL_THRESHOLD_PCT,
            "wall_s": result.wall_s,
        },
        "suite": [
            {
                **asdict(CASES[name]),
                "description": CASES[name].describe(),
                "truth": {f.name: asdict(CASES[name].truth(f.scenario)) for f in result.families},
            }
            for name in config.cases
        ],
        "rows": rows,
        "comparisons": comparisons,
        "campaigns": campaigns,
    }


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:+.2f}"


def _comparison_cells(c: Mapping[str, Any]) -> str:
    return (
        f"{c['adaptive_landed']}/{c['draws']} | {c['frozen_landed']}/{c['draws']} "
        f"| {c['landed_difference']:+d} | {c['both_landed']} "
        f"| {_pct(c['median_fuel_difference_pct'])} | {c['verdict']} |"
    )


def verdict_table(document: Mapping[str, Any]) -> str:
    """Every case and adaptive law over all families."""
    lines = [
        "| case | mismatch | law | landed adaptive | landed frozen | landed difference "
        "| both landed | median fuel difference [%] | verdict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    suite = {c["name"]: c for c in document["suite"]}
    for c in document["comparisons"]:
        if c["family"] == ALL_FAMILIES:
            lines.append(
                f"| {c['case']} | {suite[c['case']]['description']} | {c['law']} | "
                + _comparison_cells(c)
            )
    return "\n".join(lines)


def verdict_words(document: Mapping[str, Any]) -> list[str]:
    """Per adaptive law, the verdicts over all families in one sentence."""
    out = []
    laws = [law for law in document["settings"]["laws"] if law in ADAPTIVE_LAWS]
    for law in laws:
        pooled = [
            c for c in document["comparisons"] if c["family"] == ALL_FAMILIES and c["law"] == law
        ]
        parts = []
        for word in (ADAPTIVE_BETTER, FROZEN_BETTER, NO_DIFFERENCE):
            names = [c["case"] for c in pooled if c["verdict"] == word]
            parts.append(f"{word} in {len(names)}" + (f" ({', '.join(names)})" if names else ""))
        out.append(f"`{law}`, over all families: " + "; ".join(parts) + f" of {len(pooled)} cases.")
    return out


def case_tables(document: Mapping[str, Any], case: str) -> list[str]:
    """A case's two tables: every variant per family, and adaptive against frozen."""
    lines = [
        "| family | law | landed (all draws) | landed (certified) | crashed | cone violations "
        "| fuel ratio p50 |",
        "|---|---|---|---|---|---|---|",
    ]
    pooled = len(document["settings"]["families"]) > 1  # else the pooled rows repeat the family's
    for r in document["rows"]:
        if r["case"] == case and (pooled or r["family"] != ALL_FAMILIES):
            ratio = "-" if r["fuel_ratio_p50"] is None else f"{r['fuel_ratio_p50']:.4f}"
            lines.append(
                f"| {r['family']} | {r['variant']} | {r['landed']}/{r['draws']} "
                f"| {r['landed_certified']}/{r['certified']} | {r['crashed']} "
                f"| {r['cone_violated']} | {ratio} |"
            )
    comparisons = [c for c in document["comparisons"] if c["case"] == case]
    if comparisons:
        lines += [
            "",
            "| family | law | landed adaptive | landed frozen | landed difference "
            "| both landed | median fuel difference [%] | verdict |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for c in comparisons:
            if pooled or c["family"] != ALL_FAMILIES:
                lines.append(f"| {c['family']} | {c['law']} | " + _comparison_cells(c))
    return lines


def command_line(config: MismatchConfig) -> str:
    s = config.settings
    parts = ["pdg lab mismatch", f"--laws {','.join(config.laws)}", f"--draws {s.draws}"]
    parts.append(f"--seeds {','.join(map(str, s.seeds))}")
    if tuple(config.cases) != tuple(CASES):
        parts.append(f"--cases {','.join(config.cases)}")
    if config.scenarios:
        parts.append(f"--scenarios {','.join(map(str, config.scenarios))}")
    return " ".join(parts)


def mismatch_page(config: MismatchConfig, document: Mapping[str, Any], figure: str | None) -> str:
    """``mismatch.md``."""
    s = config.settings
    lines = [
        "# Model mismatch: the laws against a plant they are not told about",
        "",
        f"Generated by `{command_line(config)}`; do not edit by hand. Families: "
        f"{', '.join(document['settings']['families'])}; "
        f"{s.draws} random draws per seed (seeds {', '.join(map(str, s.seeds))}) inside each "
        "family's envelope, the same draws for every case and law, the family's disturbance "
        "on. The plant flies the case's `[truth]`; the announcement, the law and the reference "
        "see the vehicle as drawn. `critic` and `critic-cone` fly adaptive (`adapt: true`) and "
        "frozen at W(0) (`adapt: false`). *landed (certified)* counts over the draws whose "
        "reference, solved for the announced vehicle, is certified; crashes and cone "
        "violations count over all draws; the fuel ratio's median is over the certified draws "
        "the law landed.",
        "",
        "Adaptive against frozen: the landed difference is adaptive minus frozen over all "
        "draws; the fuel difference is (adaptive - frozen) / frozen per draw, its median over "
        f"the draws both landed. Verdict: *{ADAPTIVE_BETTER}* if it landed more, or as many "
        f"with a median fuel difference <= -{FUEL_THRESHOLD_PCT:g} %; *{FROZEN_BETTER}* the "
        f"other way round; else *{NO_DIFFERENCE}*.",
        "",
        "## Verdicts",
        "",
        *verdict_words(document),
        "",
        verdict_table(document),
        "",
    ]
    if figure is not None:
        lines += [f"![landed and fuel difference per case]({figure})", ""]
    suite = {c["name"]: c for c in document["suite"]}
    for case in config.cases:
        lines += [f"## {case}: {suite[case]['description']}", "", *case_tables(document, case), ""]
    return "\n".join(lines)


def write_mismatch_figure(
    config: MismatchConfig, document: Mapping[str, Any], out_dir: Path
) -> str:
    """Landed fraction per case and variant, and the median fuel difference per case and
    adaptive law (all families); the path relative to ``out_dir``."""
    from sim_vehicle.plots import pyplot

    plt = pyplot()
    folder = out_dir / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    cases = list(config.cases)
    labels = [v["label"] for v in document["settings"]["variants"]]
    rows = {(r["case"], r["variant"]): r for r in document["rows"] if r["family"] == ALL_FAMILIES}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(8.0, 1.3 * len(cases)), 8))
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        fractions = [rows[(c, label)]["landed"] / max(rows[(c, label)]["draws"], 1) for c in cases]
        top.bar(
            [i + (k - (len(labels) - 1) / 2) * width for i in range(len(cases))],
            fractions,
            width,
            label=label,
        )
    top.set_xticks(range(len(cases)), cases, rotation=20, fontsize=8)
    top.set(ylabel="landed / all draws", ylim=(0, 1.3), title="landed, every family")
    top.legend(fontsize=7, ncol=3, loc="upper center")
    comparisons = [c for c in document["comparisons"] if c["family"] == ALL_FAMILIES]
    laws = [law for law in config.laws if law in ADAPTIVE_LAWS]
    for law in laws:
        by_case = {c["case"]: c for c in comparisons if c["law"] == law}
        values = [by_case[c]["median_fuel_difference_pct"] for c in cases]
        bottom.plot(
            range(len(cases)),
            [np.nan if v is None else v for v in values],
            marker="o",
            label=law,
        )
    for level in (-FUEL_THRESHOLD_PCT, FUEL_THRESHOLD_PCT):
        bottom.axhline(level, color="r", ls="--", lw=1)
    bottom.axhline(0.0, color="k", lw=0.5)
    bottom.set_xticks(range(len(cases)), cases, rotation=20, fontsize=8)
    bottom.set(
        ylabel="median fuel, adaptive vs frozen [%]",
        title="fuel difference per draw, draws both landed (below 0: adaptive uses less)",
    )
    if laws:
        bottom.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "mismatch.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path.relative_to(out_dir))


def run(config: MismatchConfig) -> int:
    """Fly the suite, write OUT/mismatch.json, .md and the figure; print the verdicts.
    Returns 0."""
    result = fly_mismatch(config, None if config.settings.quiet else sys.stderr)
    document = mismatch_document(config, result)
    out = config.out_dir
    out.mkdir(parents=True, exist_ok=True)
    write_json(json_safe(document), str(out / "mismatch.json"))
    figure = write_mismatch_figure(config, document, out)
    (out / "mismatch.md").write_text(mismatch_page(config, document, figure))
    for line in verdict_words(document):
        print(line)
    print(verdict_table(document))
    print(
        f"wrote {out / 'mismatch.md'}, {out / 'mismatch.json'} and {out / figure} "
        f"in {result.wall_s:.1f} s",
        file=sys.stderr,
    )
    return 0
