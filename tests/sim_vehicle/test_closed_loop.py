"""The in-process closed loop: determinism, ZEM/ZEV precision, critic landings and the paper
critic's measured failure mode (small thrust, free fall, ground contact)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.guidance import make_law
from sim_vehicle.closed_loop import EpisodeResult, fly, guidance_problem, ic_rng
from sim_vehicle.scenario import InitialState, Scenario, load_scenario

SCENARIO: Scenario = load_scenario()
TF = SCENARIO.mission.tf_s
ALL_ICS = [(case.id, i, ic) for case in SCENARIO.cases for i, ic in enumerate(case.initial_states)]
SAMPLE_ICS = [(cid, i, ic) for cid, i, ic in ALL_ICS if i in (0, 10, 19)]


def _fly(name: str, case_id: int, index: int, ic: InitialState, seed: int, off: bool = False):
    disturbance = SCENARIO.disturbance.off if off else SCENARIO.disturbance
    return fly(
        make_law(name),
        SCENARIO.vehicle,
        SCENARIO.mission,
        disturbance,
        ic,
        ic_rng(seed, case_id, index),
    )


@pytest.fixture(scope="module")
def zemzev_off() -> dict[tuple[int, int], EpisodeResult]:
    return {(cid, i): _fly("zemzev", cid, i, ic, 0, off=True) for cid, i, ic in ALL_ICS}


@pytest.fixture(scope="module")
def paper_critic_runs() -> dict[tuple[int, int], EpisodeResult]:
    return {(cid, i): _fly("paper-critic", cid, i, ic, 0) for cid, i, ic in ALL_ICS}


def test_scenario_has_sixty_ics() -> None:
    assert len(ALL_ICS) == 60
    assert len(SAMPLE_ICS) == 9


def test_guidance_problem_mirrors_vehicle_and_mission() -> None:
    p = guidance_problem(SCENARIO.vehicle, SCENARIO.mission)
    assert (p.fx_max_n, p.fz_max_n) == (2.0e6, 0.5e6)
    assert p.dry_mass_kg == 40000.0
    assert p.exhaust_velocity_m_s == pytest.approx(9.807 * 360.0)
    assert p.tf_s == TF
    assert p.glide_slope_rad == pytest.approx(math.pi / 3)
    np.testing.assert_array_equal(p.target_m, [0.0, 0.5])


# ---------------------------------------------------------------------------------------------
# Determinism
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("case_id", "index"), [(1, 4), (3, 17)])
def test_same_seed_is_bitwise_reproducible(case_id: int, index: int) -> None:
    ic = SCENARIO.case(case_id).initial_states[index]
    a = _fly("critic", case_id, index, ic, seed=5)
    b = _fly("critic", case_id, index, ic, seed=5)
    assert a.outcome.as_dict() == b.outcome.as_dict()
    np.testing.assert_array_equal(a.trajectory.r_m, b.trajectory.r_m)
    np.testing.assert_array_equal(a.trajectory.force_n, b.trajectory.force_n)
    c = _fly("critic", case_id, index, ic, seed=6)
    assert c.outcome.as_dict() != a.outcome.as_dict()
    assert not np.array_equal(c.trajectory.r_m, a.trajectory.r_m)


def test_trajectory_shape_and_clock() -> None:
    ic = SCENARIO.case(2).initial_states[3]
    res = _fly("zemzev", 2, 3, ic, seed=0)
    tr = res.trajectory
    n = SCENARIO.mission.steps
    assert tr.t_s.shape == (n + 1,)
    assert tr.r_m.shape == (n + 1, 2)
    assert tr.force_n.shape == (n, 2)
    np.testing.assert_allclose(tr.t_s, np.arange(n + 1) * SCENARIO.mission.dt_s, atol=1e-12)
    assert res.outcome.t_end_s == pytest.approx(TF)
    np.testing.assert_array_equal(tr.r_m[0], [ic.rx_m, ic.rz_m])
    assert tr.mass_kg[0] == SCENARIO.vehicle.wet_mass_kg


# ---------------------------------------------------------------------------------------------
# ZEM/ZEV with the disturbance off: precise on every IC
# ---------------------------------------------------------------------------------------------


def test_zemzev_without_disturbance_is_precise_on_all_ics(
    zemzev_off: dict[tuple[int, int], EpisodeResult],
) -> None:
    bad = {
        key: (r.outcome.miss_m, r.outcome.touchdown_speed_m_s)
        for key, r in zemzev_off.items()
        if not (
            r.outcome.miss_m <= 0.01
            and r.outcome.touchdown_speed_m_s <= 1.0
            and not r.outcome.crashed
            and r.outcome.t_end_s == pytest.approx(TF)
        )
    }
    assert len(zemzev_off) == 60
    assert not bad, bad
    assert all(not r.outcome.box_violated for r in zemzev_off.values())


# ---------------------------------------------------------------------------------------------
# The project critic: precision landing on a sample (full sweep runs elsewhere)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("case_id", "index", "ic"), SAMPLE_ICS, ids=[f"case{c}-ic{i}" for c, i, _ in SAMPLE_ICS]
)
def test_critic_lands_precisely(case_id: int, index: int, ic: InitialState) -> None:
    out = _fly("critic", case_id, index, ic, seed=0).outcome
    assert not out.crashed
    assert not out.below_floor
    assert out.t_end_s == pytest.approx(TF)
    assert out.miss_m <= 1.0, out.miss_m
    assert out.touchdown_speed_m_s <= 1.0, out.touchdown_speed_m_s
    assert not out.box_violated
    assert out.fuel_kg < SCENARIO.vehicle.propellant_kg


# ---------------------------------------------------------------------------------------------
# The paper's critic as written: near-zero thrust, free fall into the ground
# ---------------------------------------------------------------------------------------------


def test_paper_critic_does_not_land_and_crashes_early(
    paper_critic_runs: dict[tuple[int, int], EpisodeResult],
) -> None:
    assert len(paper_critic_runs) == 60
    for key, res in paper_critic_runs.items():
        out = res.outcome
        assert not out.landed, key
        assert out.crashed, key
        assert out.t_end_s < TF - 20.0, (key, out.t_end_s)  # measured 15-18 s
        assert out.miss_m > 1.0, key


def test_paper_critic_uses_almost_no_fuel(
    paper_critic_runs: dict[tuple[int, int], EpisodeResult],
    zemzev_off: dict[tuple[int, int], EpisodeResult],
) -> None:
    limits = np.array([SCENARIO.vehicle.fx_max_n, SCENARIO.vehicle.fz_max_n])
    for key, res in paper_critic_runs.items():
        fuel = res.outcome.fuel_kg
        assert 0.0 <= fuel < 0.1 * zemzev_off[key].outcome.fuel_kg, (key, fuel)
        assert fuel < 1.0, (key, fuel)  # measured ~1e-5 kg
        peak = np.abs(res.trajectory.force_n).max(axis=0)
        assert np.all(peak < 1e-3 * limits), (key, peak)


@pytest.mark.parametrize(("case_id", "index"), [(1, 0), (2, 19), (3, 10)])
def test_paper_critic_without_disturbance_is_free_fall(case_id: int, index: int) -> None:
    """With the disturbance off the trajectory is the ballistic one and ends at the first
    sample at or after the free-fall ground-contact time."""
    ic = SCENARIO.case(case_id).initial_states[index]
    res = _fly("paper-critic", case_id, index, ic, seed=0, off=True)
    tr = res.trajectory
    g = SCENARIO.mission.gravity_m_s2
    t = tr.t_s
    ballistic = np.column_stack([ic.rx_m + ic.vx_m_s * t, ic.rz_m + ic.vz_m_s * t - 0.5 * g * t**2])
    np.testing.assert_allclose(tr.r_m, ballistic, atol=0.01)
    t_ground = (ic.vz_m_s + math.sqrt(ic.vz_m_s**2 + 2.0 * g * ic.rz_m)) / g
    dt = SCENARIO.mission.dt_s
    assert res.outcome.t_end_s == pytest.approx(math.ceil(t_ground / dt - 1e-9) * dt, abs=1e-9)
    assert res.outcome.crashed
