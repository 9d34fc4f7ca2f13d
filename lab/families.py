"""``pdg lab families``: every law on every vehicle family, with the disturbance off and on.

A family is a scenario TOML (by default every one shipped in ``sim_vehicle/scenarios``); its
draws lie inside its envelope (:func:`sim_vehicle.dispersion.envelope`). For each family, law,
disturbance setting and seed one campaign is flown (:func:`sim_vehicle.campaign.fly_campaign`,
summarised by :func:`~sim_vehicle.campaign.summarise`). A seed's draws are the same for every
law and both settings (the disturbance off takes the same variates), and each draw's certified
reference is solved once and read from the reference cache afterwards; every campaign runs on
one shared pool of worker processes.

Writes ``OUT/families.json`` (the settings, each campaign's summary and, per family, law and
setting, the summary of its seeds pooled), ``OUT/families.md`` (generated, never hand-edited)
and ``OUT/figures/``: per family the fuel-ratio distribution of each law, disturbance off
against on, and the landed fraction of every family and law.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import time
import tomllib
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, TextIO

from pdg_errors import ConfigError
from service.guidance import LAWS
from sim_vehicle.campaign import (
    REFERENCE_NODES,
    REFINE_NODES,
    CampaignConfig,
    campaign_pool,
    fly_campaign,
    json_safe,
    summarise,
)
from sim_vehicle.dispersion import envelope
from sim_vehicle.records import Record
from sim_vehicle.scenario import Scenario, load_scenario, parse_scenario
from sim_vehicle.terminal_output import write_json

DEFAULT_LAWS = ("critic-cone", "convex", "zemzev-cone")
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
DEFAULT_DRAWS = 100
DISTURBANCE_SETTINGS = (False, True)
"""The disturbance settings flown: off, then on."""

KEPT_FIELDS = (
    "draw", "law", "seed", "feasible", "reference_status", "reference_refined", "landed",
    "precise", "crashed", "cone_violated", "box_violated", "miss_m", "touchdown_speed_m_s",
    "min_glide_slope_margin_m", "fuel_kg", "fuel_ratio", "wall_s", "reference_wall_s",
)  # fmt: skip
"""What the tables keep of each record (what :func:`summarise` and the comparisons read)."""


@dataclass(frozen=True)
class Family:
    """A vehicle family: its name (the file's stem), where it came from, and its scenario."""

    name: str
    source: str
    scenario: Scenario


def shipped_families() -> list[Family]:
    """Every scenario shipped in ``sim_vehicle/scenarios``, sorted by name."""
    folder = resources.files("sim_vehicle").joinpath("scenarios")
    entries = sorted(
        (e for e in folder.iterdir() if e.name.endswith(".toml")), key=lambda e: e.name
    )
    families = []
    for entry in entries:
        text = entry.read_text()
        scenario = parse_scenario(tomllib.loads(text), entry.name)
        name = entry.name.removesuffix(".toml")
        families.append(Family(name, f"sim_vehicle/scenarios/{entry.name}", scenario))
    return families


def load_families(paths: Sequence[Path]) -> list[Family]:
    """The families of ``paths`` (none: :func:`shipped_families`); each name must be unique."""
    if not paths:
        return shipped_families()
    families = [Family(p.stem, str(p), load_scenario(p)) for p in paths]
    names = [f.name for f in families]
    if len(set(names)) != len(names):
        raise ConfigError("scenarios", f"two scenario files share a name: {names}")
    return families


@dataclass(frozen=True)
class CampaignSettings:
    """What every campaign of a lab table shares."""

    draws: int = DEFAULT_DRAWS
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    workers: int | None = None
    """Worker processes of the shared pool; None: the CPU count; 1: in this process."""
    cache_dir: Path | None = None
    """The reference cache; None: a temporary one, shared within the run alone."""
    reference_nodes: int = REFERENCE_NODES
    refine_nodes: int = REFINE_NODES
    quiet: bool = False

    def __post_init__(self) -> None:
        if not self.seeds:
            raise ConfigError("seeds", "give at least one seed")
        if any(seed < 0 for seed in self.seeds):
            raise ConfigError("seeds", f"must be >= 0, got {list(self.seeds)}")
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError("seeds", f"a seed is repeated: {list(self.seeds)}")
        self.campaign("critic-cone", 0, True)  # the campaign's own checks of every setting

    def campaign(
        self,
        law: str,
        seed: int,
        disturbance: bool,
        law_params: Mapping[str, Any] | None = None,
        cache_dir: Path | None = None,
    ) -> CampaignConfig:
        """One campaign's config."""
        return CampaignConfig(
            law=law,
            law_params=dict(law_params or {}),
            draws=self.draws,
            seed=seed,
            workers=self.workers,
            reference_nodes=self.reference_nodes,
            refine_nodes=self.refine_nodes,
            cache_dir=cache_dir,
            disturbance=disturbance,
            quiet=self.quiet,
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "draws": self.draws,
            "seeds": list(self.seeds),
            "workers": self.workers,
            "cache_dir": None if self.cache_dir is None else str(self.cache_dir),
            "reference_nodes": self.reference_nodes,
            "refine_nodes": self.refine_nodes,
        }


@dataclass(frozen=True)
class Flight:
    """One campaign of a table: a family (its scenario as flown), a law, a setting, a seed."""

    family: str
    scenario: Scenario
    law: str
    seed: int
    disturbance: bool = True
    law_params: Mapping[str, Any] = field(default_factory=dict)
    label: str = ""
    """The progress bar's name."""


class Flyer:
    """Flies campaigns one after another on one pool and one reference cache (a context)."""

    def __init__(self, settings: CampaignSettings, progress: TextIO | None) -> None:
        self.settings = settings
        self.progress = progress
        self._stack = contextlib.ExitStack()
        self.cache_dir: Path = Path()
        self.executor: Executor | None = None

    def __enter__(self) -> Flyer:
        s = self.settings
        if s.cache_dir is not None:
            self.cache_dir = s.cache_dir
        else:
            tmp = self._stack.enter_context(tempfile.TemporaryDirectory(prefix="pdg-lab-refs-"))
            self.cache_dir = Path(tmp)
        workers = s.workers or os.cpu_count() or 1
        if workers > 1:
            self.executor = self._stack.enter_context(campaign_pool(workers))
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def fly(self, flight: Flight) -> list[Record]:
        """The campaign's records, each cut to :data:`KEPT_FIELDS`."""
        config = self.settings.campaign(
            flight.law, flight.seed, flight.disturbance, flight.law_params, self.cache_dir
        )
        done = fly_campaign(
            config,
            flight.scenario,
            self.progress,
            label=flight.label or None,
            executor=self.executor,
        )
        return [{k: r[k] for k in KEPT_FIELDS} for r in done.records]


def setting_name(disturbance: bool) -> str:
    return "on" if disturbance else "off"


# --- the families table -----------------------------------------------------------------------


@dataclass(frozen=True)
class FamiliesConfig:
    out_dir: Path = Path("out/families")
    scenarios: tuple[Path, ...] = ()
    """Scenario files, one family each; empty: every shipped scenario."""
    laws: tuple[str, ...] = DEFAULT_LAWS
    settings: CampaignSettings = field(default_factory=CampaignSettings)

    def __post_init__(self) -> None:
        require_known("laws", self.laws, list(LAWS))


def require_known(field_name: str, names: Sequence[str], known: Sequence[str]) -> None:
    """A :class:`ConfigError` naming ``field_name`` unless ``names`` is a non-empty list of
    ``known`` names."""
    unknown = [name for name in names if name not in known]
    if unknown or not names:
        raise ConfigError(
            field_name, f"unknown {unknown or 'empty list'}; choose from {list(known)}"
        )


@dataclass
class FamiliesResult:
    """Every campaign's records, keyed by (family, law, disturbance, seed)."""

    families: list[Family]
    records: dict[tuple[str, str, bool, int], list[Record]]
    wall_s: float = 0.0

    def pooled(self, family: str, law: str, disturbance: bool) -> list[Record]:
        """The records of every seed of one family, law and setting."""
        return [
            r
            for (f, lw, d, _), records in self.records.items()
            if (f, lw, d) == (family, law, disturbance)
            for r in records
        ]


def fly_families(config: FamiliesConfig, progress: TextIO | None = None) -> FamiliesResult:
    """Fly every campaign of the table."""
    start = time.perf_counter()
    families = load_families(config.scenarios)
    records: dict[tuple[str, str, bool, int], list[Record]] = {}
    with Flyer(config.settings, progress) as flyer:
        for family in families:
            for seed in config.settings.seeds:
                for law in config.laws:
                    for disturbance in DISTURBANCE_SETTINGS:
                        label = f"{family.name} {law} {setting_name(disturbance)} seed {seed}"
                        flight = Flight(
                            family.name, family.scenario, law, seed, disturbance, label=label
                        )
                        records[(family.name, law, disturbance, seed)] = flyer.fly(flight)
    return FamiliesResult(families, records, time.perf_counter() - start)


def pooled_summary(records: Sequence[Record], seeds: Sequence[int]) -> dict[str, Any]:
    """:func:`summarise` over several seeds' records, naming the seeds."""
    summary = summarise(records)
    summary["seed"] = list(seeds)
    return summary


def family_facts(family: Family) -> dict[str, Any]:
    """What the page says of a family: its vehicle, mission and envelope."""
    s = family.scenario
    v, m = s.vehicle, s.mission
    return {
        "source": family.source,
        "wet_mass_kg": v.wet_mass_kg,
        "isp_s": v.isp_s,
        "fx_max_n": v.fx_max_n,
        "fz_max_n": v.fz_max_n,
        "hover_fraction": v.wet_mass_kg * m.gravity_m_s2 / v.fz_max_n,
        "tf_s": m.tf_s,
        "glide_slope_deg": m.glide_slope_deg,
        "gravity_m_s2": m.gravity_m_s2,
        "envelope": asdict(envelope(s)),
        "truth": None if s.truth is None else asdict(s.truth),
    }


def families_document(config: FamiliesConfig, result: FamiliesResult) -> dict[str, Any]:
    """What ``families.json`` holds."""
    seeds = config.settings.seeds
    campaigns = []
    pooled = []
    for family in result.families:
        for law in config.laws:
            for disturbance in DISTURBANCE_SETTINGS:
                head = {"family": family.name, "law": law, "disturbance": disturbance}
                for seed in seeds:
                    summary = summarise(result.records[(family.name, law, disturbance, seed)])
                    campaigns.append({**head, **summary})
                summary = pooled_summary(result.pooled(family.name, law, disturbance), seeds)
                pooled.append({**head, **summary})
    return {
        "settings": {
            "scenarios": [f.source for f in result.families],
            "laws": list(config.laws),
            "disturbance": [setting_name(d) for d in DISTURBANCE_SETTINGS],
            **config.settings.as_dict(),
            "wall_s": result.wall_s,
        },
        "families": {f.name: family_facts(f) for f in result.families},
        "campaigns": campaigns,
        "pooled": pooled,
    }


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, fmt)


TABLE_HEAD = (
    "| law | disturbance | draws | certified | not certified | infeasible | landed | crashed "
    "| cone violations | worst cone margin [m] | fuel ratio p50 | fuel ratio max "
    "| excluded: landed / crashed |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
)


def table_row(law: str, disturbance: bool, s: Mapping[str, Any]) -> str:
    """One law and setting of a family, from its pooled summary."""
    not_certified = (
        f"{s['uncertified']} ({s['not_lossless']} not lossless, {s['not_landed']} not landed)"
    )
    excluded = (
        f"{s['infeasible_landed'] + s['uncertified_landed']} / "
        f"{s['infeasible_crashed'] + s['uncertified_crashed']}"
    )
    ratio = s["fuel_ratio"]
    return (
        f"| {law} | {setting_name(disturbance)} | {s['draws']} | {s['feasible']} "
        f"| {not_certified} | {s['infeasible']} | {s['landed']}/{s['feasible']} "
        f"| {s['crashed']} | {s['cone_violated']} "
        f"| {_num(s['min_glide_slope_margin_m']['min'], '.2f')} "
        f"| {_num(ratio['p50'], '.4f')} | {_num(ratio['max'], '.4f')} | {excluded} |"
    )


def family_table(family: str, laws: Sequence[str], pooled: Sequence[Mapping[str, Any]]) -> str:
    """A family's table: one row per law and setting."""
    rows = {(p["law"], p["disturbance"]): p for p in pooled if p["family"] == family}
    lines = list(TABLE_HEAD)
    for law in laws:
        for disturbance in DISTURBANCE_SETTINGS:
            lines.append(table_row(law, disturbance, rows[(law, disturbance)]))
    return "\n".join(lines)


def command_line(config: FamiliesConfig) -> str:
    s = config.settings
    parts = ["pdg lab families", f"--laws {','.join(config.laws)}", f"--draws {s.draws}"]
    parts.append(f"--seeds {','.join(map(str, s.seeds))}")
    if config.scenarios:
        parts.append(f"--scenarios {','.join(map(str, config.scenarios))}")
    return " ".join(parts)


def families_page(
    config: FamiliesConfig, document: Mapping[str, Any], figures: Mapping[str, str]
) -> str:
    """``families.md``."""
    s = config.settings
    lines = [
        "# Vehicle families: every law, disturbance off and on",
        "",
        f"Generated by `{command_line(config)}`; do not edit by hand. Each family flies "
        f"{s.draws} random draws per seed (seeds {', '.join(map(str, s.seeds))}) inside its "
        "envelope, the same draws for every law and for both disturbance settings (*off*: "
        "amplitude and noise 0). *certified* counts the draws whose fuel-optimal reference "
        "is certified (lossless relaxation, its thrust lands open loop); only they enter "
        "*landed*, *crashed*, *cone violations*, the worst cone margin and the fuel ratio "
        "(fuel / reference fuel). *not certified* (by status) and *infeasible* are counted "
        "apart, and the last column says how many of those the law landed and crashed anyway. "
        "*landed*: the full definition (miss <= 1 m, speed <= 1 m/s, cone margin >= -0.5 m at "
        "every sample, thrust box).",
        "",
    ]
    for family in document["families"]:
        facts = document["families"][family]
        e = facts["envelope"]
        lines += [
            f"## {family}",
            "",
            f"`{facts['source']}`: wet mass {facts['wet_mass_kg']:.0f} kg, Isp "
            f"{facts['isp_s']:.0f} s, Fx,max {facts['fx_max_n']:.0f} N, Fz,max "
            f"{facts['fz_max_n']:.0f} N (hover {facts['hover_fraction']:.2f} of Fz,max at "
            f"ignition), tf {facts['tf_s']:g} s, glide slope {facts['glide_slope_deg']:g} deg, "
            f"g {facts['gravity_m_s2']:g} m/s^2. Envelope: rx0 {_span(e['rx0_range_m'])} m, "
            f"rz0 {_span(e['rz0_range_m'])} m, vx0 {_span(e['vx0_range_m_s'])} m/s, vz0 "
            f"{_span(e['vz0_range_m_s'])} m/s.",
            "",
            family_table(family, config.laws, document["pooled"]),
            "",
        ]
        if family in figures:
            lines += [f"![fuel ratio, {family}]({figures[family]})", ""]
    if "landed" in figures:
        lines += ["## Landed, every family", "", f"![landed fraction]({figures['landed']})", ""]
    return "\n".join(lines)


def _span(values: Sequence[float]) -> str:
    return f"[{values[0]:g}, {values[1]:g}]"


def write_family_figures(
    config: FamiliesConfig, result: FamiliesResult, out_dir: Path
) -> dict[str, str]:
    """Per family the fuel-ratio histograms (one panel per law, off against on), and the
    landed fraction of every family and law; their paths relative to ``out_dir``."""
    from sim_vehicle.plots import pyplot

    plt = pyplot()
    folder = out_dir / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    written: dict[str, str] = {}
    colours = {False: "tab:blue", True: "tab:orange"}
    for family in result.families:
        fig, axes = plt.subplots(
            1, len(config.laws), figsize=(4.2 * len(config.laws), 3.8), squeeze=False
        )
        for ax, law in zip(axes[0], config.laws, strict=True):
            for disturbance in DISTURBANCE_SETTINGS:
                ratios = [
                    r["fuel_ratio"]
                    for r in result.pooled(family.name, law, disturbance)
                    if r["fuel_ratio"] is not None
                ]
                if ratios:
                    ax.hist(
                        ratios,
                        bins=30,
                        histtype="step",
                        lw=1.5,
                        color=colours[disturbance],
                        label=f"disturbance {setting_name(disturbance)} ({len(ratios)})",
                    )
            ax.axvline(1.0, color="k", ls="--", lw=1)
            ax.set(title=law, xlabel="fuel / fuel-optimal reference", ylabel="draws")
            ax.legend(fontsize=8)
        fig.suptitle(f"{family.name}: fuel ratio over certified-feasible draws")
        fig.tight_layout()
        path = folder / f"families_{family.name}_fuel_ratio.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written[family.name] = str(path.relative_to(out_dir))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(result.families) * len(config.laws)), 4.5))
    width = 0.8 / (2 * len(config.laws))
    for k, law in enumerate(config.laws):
        for j, disturbance in enumerate(DISTURBANCE_SETTINGS):
            fractions = []
            for family in result.families:
                s = summarise(result.pooled(family.name, law, disturbance))
                fractions.append(s["landed_rate"] if s["landed_rate"] is not None else 0.0)
            offset = (2 * k + j) * width - 0.4 + width / 2
            ax.bar(
                [i + offset for i in range(len(result.families))],
                fractions,
                width,
                label=f"{law}, disturbance {setting_name(disturbance)}",
                color=f"C{k}",
                hatch="" if disturbance else "//",
                edgecolor="k",
                lw=0.5,
            )
    ax.set_xticks(range(len(result.families)), [f.name for f in result.families])
    ax.set(ylabel="landed / certified-feasible", ylim=(0, 1.05))
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    path = folder / "families_landed.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written["landed"] = str(path.relative_to(out_dir))
    return written


def run(config: FamiliesConfig) -> int:
    """Fly the table, write OUT/families.json, .md and figures; print the tables. Returns 0."""
    result = fly_families(config, None if config.settings.quiet else sys.stderr)
    document = families_document(config, result)
    out = config.out_dir
    out.mkdir(parents=True, exist_ok=True)
    write_json(json_safe(document), str(out / "families.json"))
    figures = write_family_figures(config, result, out)
    (out / "families.md").write_text(families_page(config, document, figures))
    for family in result.families:
        print(f"{family.name}:", file=sys.stdout)
        print(family_table(family.name, config.laws, document["pooled"]), file=sys.stdout)
        print(file=sys.stdout)
    print(
        f"wrote {out / 'families.md'}, {out / 'families.json'} and {out / 'figures'} "
        f"in {result.wall_s:.1f} s",
        file=sys.stderr,
    )
    return 0
