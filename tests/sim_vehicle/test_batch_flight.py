"""The batched closed loop: each row bit for bit the scalar loop of that descent alone."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import numpy as np
import pytest

from service.guidance import make_law
from sim_vehicle.batch_flight import fly_many, supports_batches
from sim_vehicle.campaign import WALL_FIELDS, CampaignConfig, run_campaign
from sim_vehicle.closed_loop import fly
from sim_vehicle.dispersion import Dispersion, dispersion_rng, draw, flight_rng
from sim_vehicle.outcome import Trajectory
from sim_vehicle.scenario import load_scenario

BASE = load_scenario()
CRASHING = Dispersion(  # low, far out and falling fast: ground contact before tf
    rx0_range_m=(3000.0, 3000.0),
    rz0_range_m=(200.0, 200.0),
    vx0_range_m_s=(0.0, 0.0),
    vz0_range_m_s=(-150.0, -150.0),
)


def assert_same_trajectory(a: Trajectory, b: Trajectory) -> None:
    for f in fields(Trajectory):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x is None or y is None:
            assert x is y, f.name
            continue
        assert x.shape == y.shape, f.name
        assert x.dtype == y.dtype, f.name
        assert np.array_equal(x, y), f.name


@pytest.mark.timeout(120)
@pytest.mark.parametrize("law_name", ["critic-cone", "zemzev"])
def test_each_row_is_the_scalar_loop_bit_for_bit(law_name: str) -> None:
    law = make_law(law_name)
    assert supports_batches(law)
    # four dispersed draws and one that crashes early (it leaves the batch mid-flight)
    specs = [Dispersion(), CRASHING, Dispersion(), Dispersion(), Dispersion()]
    draws = [draw(spec, BASE, dispersion_rng(3, i)) for i, spec in enumerate(specs)]
    flown = fly_many(
        law,
        [d.vehicle for d in draws],
        BASE.mission,
        [d.disturbance for d in draws],
        [d.initial for d in draws],
        [flight_rng(3, i) for i in range(len(draws))],
    )
    crashed = 0
    for i, (d, batch) in enumerate(zip(draws, flown, strict=True)):
        alone = fly(law, d.vehicle, BASE.mission, d.disturbance, d.initial, flight_rng(3, i))
        assert batch.outcome == alone.outcome, i
        assert_same_trajectory(batch.trajectory, alone.trajectory)
        crashed += alone.outcome.crashed
    assert crashed == 1
    assert len(flown[1].trajectory.t_s) < BASE.mission.steps + 1  # it stopped at the ground


def test_an_empty_batch_flies_nothing() -> None:
    assert fly_many(make_law("zemzev"), [], BASE.mission, [], [], []) == []


def strip_wall(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in records]


@pytest.mark.timeout(120)
def test_batched_campaign_records_are_the_one_by_one_records() -> None:
    config = CampaignConfig(draws=4, seed=5, workers=1, reference=False, batched=False)
    one_by_one = run_campaign(config, BASE)
    batched = run_campaign(CampaignConfig(draws=4, seed=5, workers=1, reference=False), BASE)
    assert strip_wall(batched) == strip_wall(one_by_one)
    assert [list(r) for r in batched] == [list(r) for r in one_by_one]  # same field order
