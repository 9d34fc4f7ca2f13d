"""The campaign's reference cache: the same records with and without it, keyed by content."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from sim_vehicle import certification, reference, reference_cache
from sim_vehicle.campaign import WALL_FIELDS, CampaignConfig, fly_campaign
from sim_vehicle.reference import draw_reference_settings
from sim_vehicle.reference_cache import (
    CachedReference,
    ReferenceCache,
    reference_key,
    solver_fingerprint,
)
from sim_vehicle.scenario import InitialState, load_scenario
from tests.pdg_command import pdg

BASE = load_scenario()


def strip_wall(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in records]


@pytest.mark.timeout(120)
def test_records_are_identical_with_a_cold_a_warm_and_no_cache(tmp_path: Path) -> None:
    config = CampaignConfig(draws=3, seed=7, workers=1, reference_nodes=20, refine_nodes=60)
    none = fly_campaign(config, BASE)
    cold = fly_campaign(replace(config, cache_dir=tmp_path), BASE)
    warm = fly_campaign(replace(config, cache_dir=tmp_path), BASE)
    assert none.cache is None
    assert cold.cache == {"dir": str(tmp_path), "hits": 0, "misses": 3}
    assert warm.cache == {"dir": str(tmp_path), "hits": 3, "misses": 0}
    assert strip_wall(cold.records) == strip_wall(none.records)
    # the solve's wall time comes from the entry too: only the flights' differ
    assert [{**r, "wall_s": 0} for r in warm.records] == [{**r, "wall_s": 0} for r in cold.records]
    assert all(r["reference_status"] == "optimal" for r in warm.records)
    assert len(list(tmp_path.glob("*/*.json"))) == 3


@pytest.mark.timeout(120)
def test_a_parallel_campaign_fills_and_reads_the_cache(tmp_path: Path) -> None:
    config = CampaignConfig(
        draws=4, seed=8, workers=2, cache_dir=tmp_path, reference_nodes=20, refine_nodes=60
    )
    cold = fly_campaign(config, BASE)
    warm = fly_campaign(replace(config, workers=1), BASE)
    assert warm.cache is not None
    assert warm.cache["hits"] == 4
    assert strip_wall(warm.records) == strip_wall(cold.records)


def test_the_key_follows_every_input() -> None:
    ic = InitialState(100.0, 1500.0, 10.0, -75.0)
    settings = draw_reference_settings(50, 500)
    fingerprint = solver_fingerprint(reference)
    key = reference_key(BASE.vehicle, BASE.mission, ic, settings, fingerprint)
    assert key == reference_key(BASE.vehicle, BASE.mission, ic, dict(settings), fingerprint)
    nudged = replace(BASE.vehicle, isp_s=math.nextafter(BASE.vehicle.isp_s, 1e9))
    others = [
        reference_key(nudged, BASE.mission, ic, settings, fingerprint),
        reference_key(BASE.vehicle, replace(BASE.mission, tf_s=49.0), ic, settings, fingerprint),
        reference_key(BASE.vehicle, BASE.mission, replace(ic, vx_m_s=11.0), settings, fingerprint),
        reference_key(
            BASE.vehicle, BASE.mission, ic, draw_reference_settings(50, 400), fingerprint
        ),
        reference_key(
            BASE.vehicle, BASE.mission, ic, settings, {**fingerprint, "clarabel": "other"}
        ),
    ]
    assert len({key, *others}) == 6


def test_certification_and_the_format_are_in_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    ic = InitialState(100.0, 1500.0, 10.0, -75.0)
    settings = draw_reference_settings(50, 500)
    fingerprint = solver_fingerprint(reference, certification)
    key = reference_key(BASE.vehicle, BASE.mission, ic, settings, fingerprint)
    assert settings["lossless_tolerance"] == certification.LOSSLESS_TOLERANCE
    looser = {**settings, "lossless_tolerance": 1e-3}
    assert reference_key(BASE.vehicle, BASE.mission, ic, looser, fingerprint) != key
    assert fingerprint["source"] != solver_fingerprint(reference)["source"]
    monkeypatch.setattr(reference_cache, "FORMAT", 1)  # entries made before certification
    assert reference_key(BASE.vehicle, BASE.mission, ic, settings, fingerprint) != key


def test_entries_round_trip_and_a_broken_one_is_a_miss(tmp_path: Path) -> None:
    cache = ReferenceCache(tmp_path)
    solved = CachedReference(
        "not_landed", 1234.5678901234567, 100, 0.01, "optimal", 1e-9, 1.5, 0.25, -2.0
    )
    nan = math.nan
    unsolved = CachedReference("infeasible", nan, 500, 0.3, "infeasible", nan, nan, nan, nan)
    cache.put("ab" + "0" * 62, solved)
    cache.put("cd" + "0" * 62, unsolved)
    assert cache.get("ab" + "0" * 62) == solved
    got = cache.get("cd" + "0" * 62)
    assert got is not None
    assert got.status == "infeasible"
    assert not got.certified
    assert math.isnan(got.fuel_kg)
    assert math.isnan(got.open_loop_miss_m)
    path = tmp_path / "ab" / ("ab" + "0" * 62 + ".json")
    stored = json.loads(path.read_text())
    assert stored["fuel_kg"] == 1234.5678901234567
    assert (stored["status"], stored["solver_status"]) == ("not_landed", "optimal")
    path.write_text("{not json")
    assert cache.get("ab" + "0" * 62) is None
    assert cache.get("ef" + "0" * 62) is None
    assert (cache.hits, cache.misses) == (2, 2)


@pytest.mark.timeout(120)
def test_command_uses_the_cache_folder_or_none(tmp_path: Path) -> None:
    args = ("campaign", "--draws", "2", "--workers", "1", "--reference-nodes", "20", "--quiet")
    cached = pdg(*args, "--cache-dir", str(tmp_path), "--json", "-", timeout=110)
    assert cached.returncode == 0, cached.stderr
    summary = json.loads(cached.stdout)["summary"]
    assert summary["reference_cache"] == {"dir": str(tmp_path), "hits": 0, "misses": 2}
    assert "references: 0 from the cache, 2 solved" in cached.stderr
    uncached = pdg(*args, "--no-cache", "--json", "-", timeout=110)
    assert uncached.returncode == 0, uncached.stderr
    assert json.loads(uncached.stdout)["summary"]["reference_cache"] is None
