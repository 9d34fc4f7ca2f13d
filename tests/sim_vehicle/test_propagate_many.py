"""``propagate_many``: N vehicles in one call, bit for bit ``propagate`` of each row alone.

The oracle is the scalar integrator ``propagate`` had before it became ``propagate_many``'s
one-row case, copied here verbatim; the recorded descents in ``data/`` were flown with it
(``pdg simulate``, case 1, ICs 0, 10 and 19, seed 0, the default law).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sim_vehicle import dynamics
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.disturbance import DisturbanceSample, noise_table
from sim_vehicle.dynamics import Plant, TruthState, clip_to_box, propagate, propagate_many
from sim_vehicle.lander import Lander
from sim_vehicle.scenario import Disturbance, Mission, Vehicle, load_scenario

SCENARIO = load_scenario()
VEHICLE, MISSION, DISTURBANCE = SCENARIO.vehicle, SCENARIO.mission, SCENARIO.disturbance
DATA = Path(__file__).parent / "data" / "lockstep_descents_case1.npz"
RECORDED_ICS = (0, 10, 19)


def reference_propagate(
    state: TruthState,
    force_n: np.ndarray,
    vehicle: Vehicle,
    mission: Mission,
    disturbance: DisturbanceSample,
) -> TruthState:
    """``propagate`` as it was before ``propagate_many`` (commit 3e27507), verbatim."""
    forces = clip_to_box(np.asarray(force_n, dtype=float), vehicle)
    if forces.ndim == 1:
        forces = np.broadcast_to(forces, (mission.substeps, 2))
    rows = forces.tolist()
    h = mission.dt_s / mission.substeps
    c = vehicle.exhaust_velocity_m_s
    g = mission.gravity_m_s2
    dry = vehicle.dry_mass_kg
    rx, rz = state.r_m.tolist()
    vx, vz = state.v_m_s.tolist()
    m = float(state.mass_kg)
    model = disturbance.model
    amp, omega = model.amplitude_m_s2, model.frequency_rad_s
    nx, nz = disturbance.noise_m_s2.tolist()
    t = state.t_s
    half = 0.5 * h
    w = h / 6.0
    wave0 = amp * math.sin(omega * t)
    for i in range(mission.substeps):
        fx, fz = rows[i] if m > dry else (0.0, 0.0)
        mdot = -math.hypot(fx, fz) / c
        wave1 = amp * math.sin(omega * (t + half))
        wave2 = amp * math.sin(omega * (t + h))
        dx0, dz0 = wave0 + nx, wave0 + nz
        dx1, dz1 = wave1 + nx, wave1 + nz
        dx2, dz2 = wave2 + nx, wave2 + nz
        a1, b1 = fx / m + dx0, fz / m - g + dz0
        vx2, vz2, m2 = vx + half * a1, vz + half * b1, m + half * mdot
        a2, b2 = fx / m2 + dx1, fz / m2 - g + dz1
        vx3, vz3, m3 = vx + half * a2, vz + half * b2, m + half * mdot
        a3, b3 = fx / m3 + dx1, fz / m3 - g + dz1
        vx4, vz4, m4 = vx + h * a3, vz + h * b3, m + h * mdot
        a4, b4 = fx / m4 + dx2, fz / m4 - g + dz2
        rx = rx + w * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4)
        rz = rz + w * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4)
        vx = vx + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vz = vz + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        m = max(m + w * (mdot + 2.0 * mdot + 2.0 * mdot + mdot), dry)
        t += h
        wave0 = wave2
    r = np.array((rx, rz))
    v = np.array((vx, vz))
    return TruthState(t_s=state.t_s + mission.dt_s, r_m=r, v_m_s=v, mass_kg=m)


def _bits(a: np.ndarray) -> np.ndarray:
    """The raw bit patterns (so -0.0 and 0.0, or two NaNs, compare as they are)."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


Rows = tuple[np.ndarray, np.ndarray, np.ndarray, list[Vehicle], list[Disturbance], np.ndarray]


def _random_rows(rng: np.random.Generator, n: int, *, per_substep: bool, same_time: bool) -> Rows:
    """N varied vehicles mid-descent: some out of propellant or about to run out, thrust
    inside and beyond the box, dispersed vehicles and disturbances, shared or spread times."""
    vehicles = [
        replace(
            VEHICLE,
            isp_s=VEHICLE.isp_s * rng.uniform(0.9, 1.1),
            fx_max_n=VEHICLE.fx_max_n * rng.uniform(0.9, 1.1),
            fz_max_n=VEHICLE.fz_max_n * rng.uniform(0.9, 1.1),
        )
        for _ in range(n)
    ]
    disturbances = [
        Disturbance(rng.uniform(0.0, 0.8), rng.choice([0.2, 0.35]), 0.1) for _ in range(n)
    ]
    dry = np.array([v.dry_mass_kg for v in vehicles])
    mass = dry + rng.choice([0.0, 1e-3, 5.0, 3000.0], size=n) * rng.uniform(0.5, 1.0, n)
    x = np.column_stack(
        [
            rng.uniform(-2000, 2000, n),
            rng.uniform(0, 1900, n),
            rng.uniform(-50, 200, n),
            rng.uniform(-90, 5, n),
            mass,
        ]
    )
    shape = (n, MISSION.substeps, 2) if per_substep else (n, 2)
    force = rng.uniform(-3.5e6, 3.5e6, shape)
    force[rng.random(n) < 0.1] = 0.0
    if same_time:
        t = np.full(n, MISSION.dt_s * rng.integers(0, MISSION.steps))
    else:
        t = MISSION.dt_s * rng.integers(0, MISSION.steps, n).astype(float)
    noise = rng.normal(0.0, 0.1, (n, 2))
    return t, x, force, vehicles, disturbances, noise


def _reference_rows(
    t: np.ndarray,
    x: np.ndarray,
    force: np.ndarray,
    vehicles: list[Vehicle],
    disturbances: list[Disturbance],
    noise: np.ndarray,
) -> np.ndarray:
    out = []
    for k in range(len(t)):
        state = TruthState(float(t[k]), x[k, :2].copy(), x[k, 2:4].copy(), float(x[k, 4]))
        sample = DisturbanceSample(disturbances[k], noise[k].copy())
        nxt = reference_propagate(state, force[k], vehicles[k], MISSION, sample)
        out.append(nxt.as_vector())
    return np.array(out)


@pytest.mark.parametrize("n", [1, 2, 7, dynamics.ROWS_VECTORISED_FROM - 1, 32, 33, 100, 1000])
@pytest.mark.parametrize("per_substep", [False, True])
@pytest.mark.parametrize("same_time", [False, True])
def test_every_row_is_propagate_of_that_row_bit_for_bit(
    n: int, per_substep: bool, same_time: bool
) -> None:
    rng = np.random.default_rng([n, per_substep, same_time])
    t, x, force, vehicles, disturbances, noise = _random_rows(
        rng, n, per_substep=per_substep, same_time=same_time
    )
    expected = _reference_rows(t, x, force, vehicles, disturbances, noise)
    got = propagate_many(t, x, force, Plant.of(vehicles, disturbances), MISSION, noise)
    assert got.shape == (n, 5)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(_bits(got), _bits(expected))


@pytest.mark.parametrize("n", [1, 5, 64])
def test_both_operand_kinds_agree_at_any_n(n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Forcing the array path at small N, and the row path at large N, changes no bit."""
    rng = np.random.default_rng(n)
    t, x, force, vehicles, disturbances, noise = _random_rows(
        rng, n, per_substep=bool(n % 2), same_time=False
    )
    plant = Plant.of(vehicles, disturbances)
    results = []
    for threshold in (1, 10**9):
        monkeypatch.setattr(dynamics, "ROWS_VECTORISED_FROM", threshold)
        results.append(propagate_many(t, x, force, plant, MISSION, noise))
    np.testing.assert_array_equal(_bits(results[0]), _bits(results[1]))


def test_propagate_is_the_reference_on_random_states() -> None:
    rng = np.random.default_rng(7)
    for per_substep in (False, True):
        t, x, force, vehicles, disturbances, noise = _random_rows(
            rng, 200, per_substep=per_substep, same_time=False
        )
        for k in range(len(t)):
            state = TruthState(float(t[k]), x[k, :2].copy(), x[k, 2:4].copy(), float(x[k, 4]))
            sample = DisturbanceSample(disturbances[k], noise[k].copy())
            got = propagate(state, force[k], vehicles[k], MISSION, sample)
            want = reference_propagate(state, force[k], vehicles[k], MISSION, sample)
            assert got.t_s == want.t_s
            assert type(got.mass_kg) is float
            np.testing.assert_array_equal(_bits(got.as_vector()), _bits(want.as_vector()))


def _recorded() -> dict[int, dict[str, np.ndarray]]:
    blob = np.load(DATA)
    keys = ("t_s", "r_m", "v_m_s", "mass_kg", "force_n")
    return {ic: {k: blob[f"ic{ic:02d}_{k}"] for k in keys} for ic in RECORDED_ICS}


def _row(r: dict[str, np.ndarray], k: int) -> list[float]:
    return [*r["r_m"][k], *r["v_m_s"][k], r["mass_kg"][k]]


def test_recorded_descents_replay_bit_for_bit_as_one_batch() -> None:
    """The three recorded descents flown together, one ``propagate_many`` per sample (the
    recorded thrust as the lander received it, the same noise stream), give every recorded
    state; so does each alone through ``Lander``."""
    recorded = _recorded()
    case = SCENARIO.case(1)
    noises = {ic: noise_table(DISTURBANCE, ic_rng(0, 1, ic), MISSION.steps) for ic in RECORDED_ICS}
    steps = min(len(r["force_n"]) for r in recorded.values())
    x = np.array([_row(recorded[ic], 0) for ic in RECORDED_ICS])
    plant = Plant.of(VEHICLE, DISTURBANCE, n=len(RECORDED_ICS))
    for k in range(steps):
        force = np.array([recorded[ic]["force_n"][k] for ic in RECORDED_ICS])
        noise = np.array([noises[ic][k] for ic in RECORDED_ICS])
        t = np.full(len(RECORDED_ICS), k * MISSION.dt_s)
        x = propagate_many(t, x, force, plant, MISSION, noise)
        want = np.array([_row(recorded[ic], k + 1) for ic in RECORDED_ICS])
        np.testing.assert_array_equal(_bits(x), _bits(want))
    for ic in RECORDED_ICS:
        r = recorded[ic]
        lander = Lander(VEHICLE, MISSION, DISTURBANCE, case.initial_states[ic], ic_rng(0, 1, ic))
        for force in r["force_n"]:
            lander.step(force)
        tr = lander.trajectory()
        for key in ("t_s", "r_m", "v_m_s", "mass_kg", "force_n"):
            np.testing.assert_array_equal(getattr(tr, key), r[key])


def test_recorded_descent_in_a_large_mixed_batch() -> None:
    """One recorded descent's rows stay bit for bit the same inside a batch of 500 others in
    other states and at other times (the array path)."""
    r = _recorded()[10]
    noise_k = noise_table(DISTURBANCE, ic_rng(0, 1, 10), MISSION.steps)
    rng = np.random.default_rng(3)
    t, x, force, vehicles, disturbances, noise = _random_rows(
        rng, 500, per_substep=False, same_time=False
    )
    vehicles[123], disturbances[123] = VEHICLE, DISTURBANCE
    plant = Plant.of(vehicles, disturbances)
    for k in range(0, len(r["force_n"]), 37):
        t[123] = k * MISSION.dt_s
        x[123] = [*r["r_m"][k], *r["v_m_s"][k], r["mass_kg"][k]]
        force[123] = r["force_n"][k]
        noise[123] = noise_k[k]
        got = propagate_many(t, x, force, plant, MISSION, noise)[123]
        want = [*r["r_m"][k + 1], *r["v_m_s"][k + 1], r["mass_kg"][k + 1]]
        np.testing.assert_array_equal(_bits(got), _bits(np.array(want)))


def test_plant_of_broadcasts_and_takes_rows() -> None:
    plant = Plant.of(VEHICLE, DISTURBANCE, n=3)
    assert plant.n == 3
    np.testing.assert_array_equal(plant.dry_mass_kg, [VEHICLE.dry_mass_kg] * 3)
    other = replace(VEHICLE, isp_s=200.0)
    mixed = Plant.of([VEHICLE, other], DISTURBANCE)
    assert mixed.n == 2
    assert mixed.take([1]).exhaust_velocity_m_s[0] == other.exhaust_velocity_m_s
    with pytest.raises(ValueError, match="vehicles and disturbances"):
        Plant.of([VEHICLE, other], [DISTURBANCE] * 3)


def test_shapes_are_checked() -> None:
    plant = Plant.of(VEHICLE, DISTURBANCE, n=2)
    t, x, noise = np.zeros(2), np.ones((2, 5)), np.zeros((2, 2))
    with pytest.raises(ValueError, match="force_n"):
        propagate_many(t, x, np.zeros((2, 3)), plant, MISSION, noise)
    with pytest.raises(ValueError, match="x must be"):
        propagate_many(t, np.ones((2, 4)), np.zeros((2, 2)), plant, MISSION, noise)
    with pytest.raises(ValueError, match="2 rows"):
        propagate_many(t, x, np.zeros((2, 2)), Plant.of(VEHICLE, DISTURBANCE, n=3), MISSION, noise)


@pytest.mark.parametrize("vectorised_from", [1, 10**9])
def test_burn_out_at_the_edge_of_the_sample_bit_for_bit(
    vectorised_from: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Masses that run out of propellant just inside, at or just past the end of the sample
    (where the integrator stops looking at the cut-off and the floor), and masses a few ulps
    above the dry mass under a tiny thrust: every row as the reference flies it."""
    monkeypatch.setattr(dynamics, "ROWS_VECTORISED_FROM", vectorised_from)
    dry, c, dt = VEHICLE.dry_mass_kg, VEHICLE.exhaust_velocity_m_s, MISSION.dt_s
    rows = []
    for force in (np.array([3.0e5, 4.0e5]), np.array([1e-9, 1e-9]), np.array([2.0e6, 5.0e5])):
        burnt = float(np.hypot(*force)) / c * dt  # propellant one sample burns
        for factor in (0.5, 0.999999, 1.0, 1.000001, 2.0, 3.999999, 4.0, 4.000001, 8.0):
            rows.append((dry + factor * burnt, force))
        for ulps in (1, 2, 3, 10):
            rows.append((dry + ulps * np.spacing(dry), force))
    n = len(rows)
    x = np.array([[0.0, 1000.0, 10.0, -20.0, m] for m, _ in rows])
    force = np.array([f for _, f in rows])
    t, noise = np.full(n, 2.0), np.zeros((n, 2))
    vehicles, disturbances = [VEHICLE] * n, [DISTURBANCE] * n
    expected = _reference_rows(t, x, force, vehicles, disturbances, noise)
    got = propagate_many(t, x, force, Plant.of(VEHICLE, DISTURBANCE, n=n), MISSION, noise)
    np.testing.assert_array_equal(_bits(got), _bits(expected))
    assert np.any(expected[:, 4] == dry)  # some ran out
