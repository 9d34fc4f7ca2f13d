"""Truth dynamics (eq. 1, mass flow sign corrected) and the disturbance model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim_vehicle.disturbance import DisturbanceSample, noise_table
from sim_vehicle.dynamics import TruthState, clip_to_box, propagate
from sim_vehicle.scenario import Disturbance, Mission, Vehicle, load_scenario

SCENARIO = load_scenario()
VEHICLE: Vehicle = SCENARIO.vehicle
MISSION: Mission = SCENARIO.mission
G = MISSION.gravity_m_s2
C = VEHICLE.exhaust_velocity_m_s
DT = MISSION.dt_s
QUIET = DisturbanceSample(Disturbance(0.0, 0.2, 0.0), np.zeros(2))


def _state(t=0.0, r=(100.0, 1500.0), v=(20.0, -75.0), m=None) -> TruthState:
    return TruthState(
        t, np.array(r, float), np.array(v, float), VEHICLE.wet_mass_kg if m is None else m
    )


def _fly(state: TruthState, force, n: int, disturbance=QUIET, vehicle=VEHICLE) -> list[TruthState]:
    out = [state]
    for _ in range(n):
        state = propagate(state, np.asarray(force, float), vehicle, MISSION, disturbance)
        out.append(state)
    return out


def test_zero_thrust_is_ballistic() -> None:
    s0 = _state()
    states = _fly(s0, [0.0, 0.0], 50)
    for k, s in enumerate(states):
        t = k * DT
        assert s.t_s == pytest.approx(t, abs=1e-12)
        expected_r = s0.r_m + s0.v_m_s * t + 0.5 * np.array([0.0, -G]) * t**2
        expected_v = s0.v_m_s + np.array([0.0, -G]) * t
        np.testing.assert_allclose(s.r_m, expected_r, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(s.v_m_s, expected_v, rtol=1e-12, atol=1e-11)
        assert s.mass_kg == VEHICLE.wet_mass_kg


def test_constant_thrust_mass_flow_and_rocket_equation() -> None:
    """m' = -|F|/c (mass decreases), and v follows the rocket equation under constant F."""
    force = np.array([3.0e5, 4.0e5])  # |F| = 5e5 N, inside the box
    s0 = _state()
    n = 20
    states = _fly(s0, force, n)
    k = 5.0e5 / C
    for j, s in enumerate(states):
        t = j * DT
        m_exact = s0.mass_kg - k * t
        assert s.mass_kg == pytest.approx(m_exact, rel=1e-12)
        dv = (force / 5.0e5) * C * np.log(s0.mass_kg / m_exact) + np.array([0.0, -G]) * t
        np.testing.assert_allclose(s.v_m_s, s0.v_m_s + dv, rtol=1e-10, atol=1e-9)
    one = states[1]
    assert s0.mass_kg - one.mass_kg == pytest.approx(5.0e5 * DT / C, rel=1e-9)
    assert one.mass_kg < s0.mass_kg


def test_clip_to_box() -> None:
    np.testing.assert_array_equal(
        clip_to_box(np.array([5e6, -7e6]), VEHICLE), [VEHICLE.fx_max_n, -VEHICLE.fz_max_n]
    )
    inside = np.array([-1.5e6, 2.5e5])
    np.testing.assert_array_equal(clip_to_box(inside, VEHICLE), inside)


def test_propagate_clips_thrust_to_box() -> None:
    s0 = _state()
    huge = propagate(s0, np.array([1e9, -1e9]), VEHICLE, MISSION, QUIET)
    edge = propagate(s0, np.array([VEHICLE.fx_max_n, -VEHICLE.fz_max_n]), VEHICLE, MISSION, QUIET)
    np.testing.assert_array_equal(huge.as_vector(), edge.as_vector())
    # and the clip matters: an unclipped 1e9 N would have changed vx by far more
    assert abs(huge.v_m_s[0] - s0.v_m_s[0]) < 1.1 * VEHICLE.fx_max_n / VEHICLE.dry_mass_kg * DT


def test_engine_cuts_off_at_dry_mass() -> None:
    tiny = replace(VEHICLE, wet_mass_kg=VEHICLE.dry_mass_kg + 20.0, propellant_kg=20.0)
    dry = tiny.dry_mass_kg
    s0 = _state(m=tiny.wet_mass_kg)
    force = np.array([tiny.fx_max_n, tiny.fz_max_n])
    states = _fly(s0, force, 10, vehicle=tiny)
    masses = np.array([s.mass_kg for s in states])
    assert np.all(np.diff(masses) <= 0.0)
    assert np.all(masses >= dry)
    assert masses[-1] == dry
    # once dry, thrust has no effect: the step is pure free fall
    at_dry = [j for j, s in enumerate(states[:-1]) if s.mass_kg == dry]
    assert at_dry, "propellant should run out within ten samples"
    for j in at_dry:
        a, b = states[j], states[j + 1]
        np.testing.assert_allclose(b.v_m_s - a.v_m_s, [0.0, -G * DT], atol=1e-12)
        np.testing.assert_allclose(
            b.r_m - a.r_m, a.v_m_s * DT + 0.5 * np.array([0.0, -G]) * DT**2, atol=1e-10
        )


def test_no_propellant_no_thrust_acceleration() -> None:
    s0 = _state(m=VEHICLE.dry_mass_kg)
    thrusting = propagate(s0, np.array([1e6, 5e5]), VEHICLE, MISSION, QUIET)
    coasting = propagate(s0, np.zeros(2), VEHICLE, MISSION, QUIET)
    np.testing.assert_array_equal(thrusting.as_vector(), coasting.as_vector())
    assert thrusting.mass_kg == VEHICLE.dry_mass_kg


def test_constant_noise_adds_to_acceleration() -> None:
    noise = np.array([0.3, -0.2])
    sample = DisturbanceSample(Disturbance(0.0, 0.2, 0.1), noise)
    s0 = _state()
    s1 = propagate(s0, np.zeros(2), VEHICLE, MISSION, sample)
    np.testing.assert_allclose(s1.v_m_s - s0.v_m_s, (noise + np.array([0.0, -G])) * DT, atol=1e-12)


def test_sinusoidal_disturbance_integrates_to_cosine() -> None:
    """With A sin(w t) and no noise, the velocity change over a sample is A(cos w t0 - cos w t1)/w
    (RK4 on a smooth forcing: agreement to high precision)."""
    model = Disturbance(0.5, 0.2, 0.0)
    sample = DisturbanceSample(model, np.zeros(2))
    t0 = 3.7
    s0 = _state(t=t0)
    s1 = propagate(s0, np.zeros(2), VEHICLE, MISSION, sample)
    w, A = 0.2, 0.5
    expected = A * (np.cos(w * t0) - np.cos(w * (t0 + DT))) / w
    np.testing.assert_allclose(s1.v_m_s - s0.v_m_s, expected + np.array([0.0, -G * DT]), atol=1e-12)


def test_same_seed_same_draws() -> None:
    model = SCENARIO.disturbance
    assert noise_table(model, np.random.default_rng(42), 3).shape == (3, 2)
    seq1 = noise_table(model, np.random.default_rng(7), 100)
    seq2 = noise_table(model, np.random.default_rng(7), 100)
    np.testing.assert_array_equal(seq1, seq2)
    assert not np.array_equal(seq1, noise_table(model, np.random.default_rng(8), 100))


def test_noise_table_is_the_per_sample_draws() -> None:
    """One call for the whole descent gives what two normals per sample in turn give."""
    model = SCENARIO.disturbance
    rng = np.random.default_rng(11)
    one_by_one = np.array([model.sigma_m_s2 * rng.standard_normal(2) for _ in range(500)])
    np.testing.assert_array_equal(noise_table(model, np.random.default_rng(11), 500), one_by_one)


def test_noise_scale_matches_sigma() -> None:
    model = Disturbance(0.0, 0.2, 0.1)
    noise = noise_table(model, np.random.default_rng(0), 20000)
    assert noise.std(axis=0) == pytest.approx([0.1, 0.1], rel=0.03)
    assert np.all(np.abs(noise.mean(axis=0)) < 0.005)


def test_zero_sigma_is_pure_sinusoid_and_keeps_stream_aligned() -> None:
    model = Disturbance(0.5, 0.2, 0.0)
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    table = noise_table(model, rng_a, 5)
    noise_table(Disturbance(0.5, 0.2, 0.1), rng_b, 5)
    for row in table:
        sample = DisturbanceSample(model, row)
        np.testing.assert_array_equal(sample.noise_m_s2, [0.0, 0.0])
        for t in (0.0, 1.3, 7.9, 49.95):
            np.testing.assert_array_equal(sample.at(t), [0.5 * np.sin(0.2 * t)] * 2)
    # the zero-sigma draws consumed the stream exactly like the noisy ones
    assert rng_a.standard_normal() == rng_b.standard_normal()


def test_disturbance_off_is_zero() -> None:
    off = SCENARIO.disturbance.off
    sample = DisturbanceSample(off, noise_table(off, np.random.default_rng(1), 1)[0])
    for t in (0.0, 2.0, 33.3):
        np.testing.assert_array_equal(sample.at(t), [0.0, 0.0])
