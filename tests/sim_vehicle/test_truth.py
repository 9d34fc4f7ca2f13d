"""``[truth]``: the plant a lander flies while its announcement and the law see ``[vehicle]``."""

from __future__ import annotations

import json
import math
import threading
import tomllib
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest

from pdg_errors import ConfigError
from protocol.codec import Codec
from protocol.link import MavlinkLink
from protocol.transport import MemoryBus
from service.config import ServiceConfig
from service.guidance import DEFAULT_LAW, make_law
from sim_vehicle.announcement import announcement_of
from sim_vehicle.batch_flight import fly_many
from sim_vehicle.closed_loop import fly, ic_rng
from sim_vehicle.disturbance import DisturbanceSample
from sim_vehicle.dynamics import Plant, TruthState, propagate, propagate_many
from sim_vehicle.fleet import fly_fleet
from sim_vehicle.lander import Lander, step_many
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime
from sim_vehicle.scenario import (
    G0_M_S2,
    Disturbance,
    Scenario,
    Truth,
    Vehicle,
    load_scenario,
    parse_scenario,
)
from sim_vehicle.simulate import SimulateConfig, run
from tests.scenario_text import SHORT_APPROACH
from tests.sim_vehicle.guidance_bus import served_bus

pytestmark = pytest.mark.timeout(60)

PAPER = load_scenario()
VEHICLE, MISSION = PAPER.vehicle, PAPER.mission
CALM = Disturbance(0.0, 0.2, 0.0)
DATA = Path(__file__).parent / "data" / "lockstep_descents_case1.npz"

FOUR_LANDERS = (
    SHORT_APPROACH[: SHORT_APPROACH.rindex("]")]
    + "  { rx_m = 3.0, rz_m = 45.0, vx_m_s = 0.5, vz_m_s = -6.0 },\n"
    + "  { rx_m = 0.0, rz_m = 55.0, vx_m_s = -0.5, vz_m_s = -8.5 },\n]\n"
)
"""The short approach of the realtime tests with two more landers."""
MISMATCH = Truth(
    thrust_scale=0.88, thrust_lag_s=0.2, bias_x_m_s2=0.25, bias_z_m_s2=-0.3, isp_s=324.0
)
"""Every kind of mismatch at once: a thrust deficit, a lagging engine, a bias, a low Isp."""


def load_scenario_text(text: str) -> Scenario:
    return parse_scenario(tomllib.loads(text))


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def _lander(truth: Truth | None, disturbance: Disturbance = CALM) -> Lander:
    return Lander(
        VEHICLE,
        MISSION,
        disturbance,
        PAPER.case(1).initial_states[10],
        np.random.default_rng(0),
        truth,
    )


def _dv(lander: Lander, force: list[float]) -> np.ndarray:
    """The velocity change of one sample flown on ``force``."""
    v0 = lander.state.v_m_s.copy()
    lander.step(np.array(force))
    return lander.state.v_m_s - v0


# --- the table ---------------------------------------------------------------------------------


def _scenario_file(tmp_path: Path, truth: str, base: str = SHORT_APPROACH) -> Path:
    path = tmp_path / "truth.toml"
    path.write_text(base + "\n[truth]\n" + truth)
    return path


@pytest.mark.parametrize(
    ("truth", "field"),
    [
        ("thrust_lag_s = -0.1\n", "truth.thrust_lag_s"),
        ("thrust_scale = 0.0\n", "truth.thrust_scale"),
        ("thrust_scale = nan\n", "truth.thrust_scale"),
        ("thrust_lag_s = 'slow'\n", "truth.thrust_lag_s"),
        ("bias_x_m_s2 = 1e12\n", "truth.bias_x_m_s2"),
        ("isp_s = -5.0\n", "truth.isp_s"),
        ("fz_max_n = 0.0\n", "truth.fz_max_n"),
        ("propellant_kg = 60000.0\n", "truth.propellant_kg"),
        ("wet_mass_kg = 10000.0\n", "truth.wet_mass_kg"),
        ("thrust_delay_s = 0.1\n", "truth.thrust_delay_s"),
    ],
)
def test_a_bad_field_is_named(tmp_path: Path, truth: str, field: str) -> None:
    path = _scenario_file(tmp_path, truth)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == field
    assert str(path) in str(info.value)


def test_a_truth_that_is_not_a_table_is_named(tmp_path: Path) -> None:
    path = tmp_path / "truth.toml"
    path.write_text("truth = 3\n" + SHORT_APPROACH)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == "truth"


def test_the_table_is_read_and_the_announcement_stays_the_vehicle(tmp_path: Path) -> None:
    scenario = load_scenario(
        _scenario_file(tmp_path, "thrust_scale = 0.9\nthrust_lag_s = 0.2\nisp_s = 324.0\n")
    )
    assert scenario.truth == Truth(thrust_scale=0.9, thrust_lag_s=0.2, isp_s=324.0)
    assert scenario.plant_vehicle == replace(scenario.vehicle, isp_s=324.0)
    assert PAPER.truth is None
    assert PAPER.plant_vehicle is PAPER.vehicle
    # the vehicle announces [vehicle]; its lander flies the plant
    runtime = VehicleRuntime(
        VehicleConfig(),
        scenario,
        scenario.case(1).initial_states[0],
        MavlinkLink(MemoryBus().endpoint("lander-1"), Codec(1, 1)),
        np.random.default_rng(0),
    )
    assert runtime.announcement == announcement_of(scenario.vehicle, scenario.mission)
    assert runtime.lander.plant_vehicle.isp_s == 324.0
    assert runtime.lander.truth == scenario.truth


def test_a_dispersed_draw_that_the_truth_leaves_without_dry_mass_is_named() -> None:
    truth = Truth(propellant_kg=39000.0)  # the paper's wet 56 t holds 40 t dry: fine
    assert truth.plant_vehicle(VEHICLE).dry_mass_kg == 17000.0
    light = replace(VEHICLE, wet_mass_kg=38000.0, propellant_kg=1000.0)
    with pytest.raises(ConfigError) as info:
        truth.plant_vehicle(light)
    assert info.value.field == "truth.propellant_kg"


# --- absent or neutral: today's dynamics, bit for bit -------------------------------------------


def test_no_truth_and_a_neutral_truth_replay_the_recorded_descent_bit_for_bit() -> None:
    """The recorded descent (flown before ``[truth]`` existed) replays exactly through a
    lander with no truth and through one with a truth that changes nothing."""
    recorded = np.load(DATA)
    initial = PAPER.case(1).initial_states[10]
    for truth in (None, Truth(), Truth(isp_s=VEHICLE.isp_s, fz_max_n=VEHICLE.fz_max_n)):
        lander = Lander(VEHICLE, MISSION, PAPER.disturbance, initial, ic_rng(0, 1, 10), truth)
        for force in recorded["ic10_force_n"]:
            lander.step(force)
        tr = lander.trajectory()
        for key in ("t_s", "r_m", "v_m_s", "mass_kg"):
            np.testing.assert_array_equal(getattr(tr, key), recorded[f"ic10_{key}"], key)


# --- each mismatch does what it says -----------------------------------------------------------


def test_a_thrust_scale_of_0_9_makes_the_thrust_velocity_change_10_percent_smaller() -> None:
    force = [1.0e6, 4.0e5]
    gravity = np.array([0.0, -MISSION.gravity_m_s2 * MISSION.dt_s])
    nominal, scaled = _lander(None), _lander(Truth(thrust_scale=0.9))
    dv_nominal = _dv(nominal, force) - gravity
    dv_scaled = _dv(scaled, force) - gravity
    # 10 % less thrust, over a mass that its 10 % lighter burn keeps a hair heavier
    mean_nominal = 0.5 * (VEHICLE.wet_mass_kg + nominal.state.mass_kg)
    mean_scaled = 0.5 * (VEHICLE.wet_mass_kg + scaled.state.mass_kg)
    ratio = dv_scaled / dv_nominal
    np.testing.assert_allclose(ratio, 0.9 * mean_nominal / mean_scaled, rtol=1e-8)
    np.testing.assert_allclose(ratio, 0.9, rtol=1e-4)
    burnt_nominal = VEHICLE.wet_mass_kg - nominal.state.mass_kg
    assert VEHICLE.wet_mass_kg - scaled.state.mass_kg == pytest.approx(0.9 * burnt_nominal)


def test_the_true_thrust_box_clips_what_the_plant_delivers() -> None:
    weak = _dv(_lander(Truth(fz_max_n=4.0e5)), [0.0, 5.0e5])
    at_the_limit = _dv(_lander(None), [0.0, 4.0e5])
    np.testing.assert_array_equal(_bits(weak), _bits(at_the_limit))


def test_the_lag_delays_the_thrust_as_a_first_order_response() -> None:
    """The engine starts at the first command; a step from 4e5 N to 0 on x then decays as
    4e5 exp(-t / tau), and the sample's velocity change is that thrust's impulse over m."""
    tau, dt = 0.2, MISSION.dt_s
    lander = _lander(Truth(thrust_lag_s=tau))
    _dv(lander, [4.0e5, 3.0e5])
    assert lander.state.thrust_n is not None
    np.testing.assert_array_equal(lander.state.thrust_n, [4.0e5, 3.0e5])  # settled at once
    m0 = lander.state.mass_kg
    dv = _dv(lander, [0.0, 3.0e5])
    decay = math.exp(-dt / tau)
    np.testing.assert_allclose(lander.state.thrust_n, [4.0e5 * decay, 3.0e5], rtol=1e-12)
    impulse = 4.0e5 * tau * (1.0 - decay)
    mean_mass = 0.5 * (m0 + lander.state.mass_kg)
    assert dv[0] == pytest.approx(impulse / mean_mass, rel=1e-5)
    assert abs(dv[0]) > 0.5  # and no lag would have given none: a change far above the tolerance
    # mass flow follows the delivered thrust
    flow = [math.hypot(4.0e5 * math.exp(-s / tau), 3.0e5) for s in np.linspace(0.0, dt, 2001)]
    burnt = float(np.trapezoid(flow, dx=dt / 2000)) / VEHICLE.exhaust_velocity_m_s
    assert m0 - lander.state.mass_kg == pytest.approx(burnt, rel=1e-6)


def test_a_bias_shifts_the_velocity_by_bias_times_dt() -> None:
    force = [2.0e5, 4.5e5]
    nominal = _dv(_lander(None), force)
    biased = _dv(_lander(Truth(bias_x_m_s2=0.25, bias_z_m_s2=-0.3)), force)
    np.testing.assert_allclose(biased - nominal, [0.025, -0.03], atol=1e-12)


def test_an_isp_override_changes_the_mass_flow() -> None:
    force = [3.0e5, 4.0e5]
    nominal, low = _lander(None), _lander(Truth(isp_s=0.9 * VEHICLE.isp_s))
    for lander in (nominal, low):
        lander.step(np.array(force))
    burnt = VEHICLE.wet_mass_kg - nominal.state.mass_kg
    assert burnt == pytest.approx(5.0e5 * MISSION.dt_s / VEHICLE.exhaust_velocity_m_s, rel=1e-9)
    assert VEHICLE.wet_mass_kg - low.state.mass_kg == pytest.approx(burnt / 0.9, rel=1e-9)
    assert low.plant_vehicle.exhaust_velocity_m_s == pytest.approx(G0_M_S2 * 324.0)


def test_the_plant_starts_at_its_true_mass_and_reports_its_true_propellant() -> None:
    lander = _lander(Truth(wet_mass_kg=57000.0, propellant_kg=16500.0))
    assert lander.state.mass_kg == 57000.0
    assert lander.report().propellant_kg == 16500.0
    lander.step(np.array([0.0, 4.0e5]))
    assert lander.report().propellant_kg == pytest.approx(lander.state.mass_kg - 40500.0)


# --- every path flies the same plant ------------------------------------------------------------


def _plant_rows(rows: list[tuple[Vehicle, Disturbance, Truth | None]]) -> Plant:
    plants = [Plant.of(v, d, n=1, truth=t) for v, d, t in rows]
    return Plant(*(np.concatenate([getattr(p, f.name) for p in plants]) for f in fields(Plant)))


@pytest.mark.parametrize("n", [5, 40])  # one row at a time, and as arrays
@pytest.mark.parametrize("lagged", [False, True])
def test_each_row_of_a_batch_is_its_plant_alone_bit_for_bit(n: int, lagged: bool) -> None:
    rng = np.random.default_rng(11)
    rows, states = [], []
    for k in range(n):
        lag = float(rng.uniform(0.05, 0.4)) if lagged else 0.0
        truth = (
            None
            if k % 4 == 0 and not lagged
            else Truth(
                thrust_scale=float(rng.uniform(0.8, 1.1)),
                thrust_lag_s=lag,
                bias_x_m_s2=0.0 if k % 3 == 0 else float(rng.uniform(-0.3, 0.3)),
                bias_z_m_s2=float(rng.uniform(-0.3, 0.3)),
                isp_s=None if k % 2 else float(rng.uniform(300.0, 380.0)),
                fx_max_n=None if k % 5 else 1.5e6,
            )
        )
        rows.append((VEHICLE, PAPER.disturbance, truth))
        engine = None if k % 3 == 1 or not lagged else rng.uniform(-2e6, 2e6, 2)
        states.append(
            TruthState(
                float(rng.uniform(0.0, 40.0)),
                rng.uniform(-2000.0, 2000.0, 2),
                rng.uniform(-100.0, 100.0, 2),
                float(rng.uniform(41000.0, 56000.0)),
                engine,
            )
        )
    forces = rng.uniform(-2.5e6, 2.5e6, (n, MISSION.substeps, 2))
    forces[::2, :, :] = forces[::2, :1, :]  # half of them held over the sample
    noise = rng.normal(0.0, 0.1, (n, 2))
    x = np.array([s.as_vector() for s in states])
    if lagged:
        engines = [np.full(2, np.nan) if s.thrust_n is None else s.thrust_n for s in states]
        x = np.hstack([x, np.array(engines)])
    got = propagate_many(
        np.array([s.t_s for s in states]), x, forces, _plant_rows(rows), MISSION, noise
    )
    for k, ((vehicle, disturbance, truth), state) in enumerate(zip(rows, states, strict=True)):
        force = forces[k, 0] if k % 2 == 0 else forces[k]
        alone = propagate(
            state, force, vehicle, MISSION, DisturbanceSample(disturbance, noise[k]), truth
        )
        want = alone.as_vector()
        if lagged:
            assert alone.thrust_n is not None
            want = np.concatenate([want, alone.thrust_n])
        np.testing.assert_array_equal(_bits(got[k]), _bits(want), err_msg=str(k))


def test_a_lagging_plant_needs_the_engine_columns() -> None:
    plant = Plant.of(VEHICLE, CALM, n=2, truth=Truth(thrust_lag_s=0.1))
    assert plant.lagged
    with pytest.raises(ValueError, match="engine lag"):
        propagate_many(
            np.zeros(2), np.ones((2, 5)), np.zeros((2, 2)), plant, MISSION, np.zeros((2, 2))
        )


def test_step_many_flies_lagging_and_plain_landers_as_each_alone() -> None:
    initial = PAPER.case(1).initial_states
    truths = [MISMATCH, None, MISMATCH, Truth(thrust_scale=0.9), MISMATCH, MISMATCH]

    def landers() -> list[Lander]:
        return [
            Lander(VEHICLE, MISSION, PAPER.disturbance, initial[i], ic_rng(0, 1, i), t)
            for i, t in enumerate(truths)
        ]

    batched, alone = landers(), landers()
    rng = np.random.default_rng(2)
    for _ in range(40):
        forces = [rng.uniform(-2e6, 6e5, 2) for _ in truths]
        step_many(batched, forces)
        for lander, force in zip(alone, forces, strict=True):
            lander.step(force)
    for a, b in zip(batched, alone, strict=True):
        for key in ("r_m", "v_m_s", "mass_kg", "force_n"):
            np.testing.assert_array_equal(
                getattr(a.trajectory(), key), getattr(b.trajectory(), key)
            )
        ra, rb = a.report(), b.report()
        np.testing.assert_array_equal(ra.v_m_s, rb.v_m_s)
        assert (ra.time_ms, ra.mass_kg, ra.propellant_kg) == (
            rb.time_ms,
            rb.mass_kg,
            rb.propellant_kg,
        )
        if a.lagged:
            np.testing.assert_array_equal(a.state.thrust_n, b.state.thrust_n)


@pytest.mark.parametrize("law_name", ["critic-cone", "zemzev"])
def test_a_batch_of_descents_flies_the_truth_as_the_scalar_loop(law_name: str) -> None:
    """``pdg campaign``'s in-process flights: each row is the scalar closed loop with the same
    truth, bit for bit; the truth changes the descent."""
    scenario = load_scenario_text(FOUR_LANDERS)
    law = make_law(law_name)
    ics = scenario.case(1).initial_states
    n = len(ics)
    vehicles = [replace(scenario.vehicle, isp_s=350.0 + i) for i in range(n)]  # as dispersed
    disturbances = [scenario.disturbance] * n
    flown = fly_many(
        law,
        vehicles,
        scenario.mission,
        disturbances,
        ics,
        [ic_rng(1, 1, i) for i in range(n)],
        truth=MISMATCH,
    )
    for i, batch in enumerate(flown):
        alone = fly(
            law,
            vehicles[i],
            scenario.mission,
            scenario.disturbance,
            ics[i],
            ic_rng(1, 1, i),
            MISMATCH,
        )
        assert batch.outcome == alone.outcome, i
        for key in ("t_s", "r_m", "v_m_s", "mass_kg", "force_n"):
            np.testing.assert_array_equal(
                getattr(batch.trajectory, key), getattr(alone.trajectory, key), key
            )
        plain = fly(
            law, vehicles[i], scenario.mission, scenario.disturbance, ics[i], ic_rng(1, 1, i)
        )
        assert plain.outcome.fuel_kg != alone.outcome.fuel_kg


def test_a_lockstep_fleet_flies_the_truth_as_the_in_process_loop() -> None:
    """``pdg vehicle`` and ``pdg demo``: SITL vehicles of a scenario with ``[truth]``, guided
    by a service that hears only their announcements, fly the in-process descents bit for
    bit."""
    scenario = replace(load_scenario_text(FOUR_LANDERS), truth=MISMATCH)
    ics = scenario.case(1).initial_states
    with served_bus(ServiceConfig()) as bus:
        fleet = [
            VehicleRuntime(
                VehicleConfig(name=f"lander-c1-{i:02d}", system_id=i + 1, ic_index=i),
                scenario,
                ic,
                MavlinkLink(bus.endpoint(f"lander-c1-{i:02d}"), Codec(i + 1, 1)),
                ic_rng(0, 1, i),
            )
            for i, ic in enumerate(ics)
        ]
        fly_fleet(fleet, threading.Event())
    law = make_law(DEFAULT_LAW)
    for i, (runtime, ic) in enumerate(zip(fleet, ics, strict=True)):
        summary = runtime.summary()
        assert summary.error is None
        assert summary.failsafe_samples == {"guided": runtime.lander.step_index}
        alone = fly(
            law,
            scenario.vehicle,
            scenario.mission,
            scenario.disturbance,
            ic,
            ic_rng(0, 1, i),
            scenario.truth,
        )
        assert summary.outcome == alone.outcome, i


def test_pdg_simulate_flies_the_truth_of_its_scenario_file(tmp_path: Path) -> None:
    path = _scenario_file(tmp_path, "thrust_scale = 0.88\nthrust_lag_s = 0.2\nbias_z_m_s2 = 0.3\n")
    scenario = load_scenario(path)
    plain = tmp_path / "plain.toml"
    plain.write_text(SHORT_APPROACH)
    records = {}
    for name, scenario_path in (("truth", path), ("plain", plain)):
        out = tmp_path / f"{name}.json"
        config = SimulateConfig(
            law="zemzev", scenario_path=scenario_path, json_path=str(out), quiet=True
        )
        assert run(config) == 0
        records[name] = json.loads(out.read_text())
    law = make_law("zemzev")
    for record, ic in zip(records["truth"], scenario.case(1).initial_states, strict=True):
        alone = fly(
            law,
            scenario.vehicle,
            scenario.mission,
            scenario.disturbance,
            ic,
            ic_rng(0, 1, record["ic"]),
            scenario.truth,
        )
        assert record["fuel_kg"] == alone.outcome.fuel_kg
        assert record["miss_m"] == alone.outcome.miss_m
    assert [r["fuel_kg"] for r in records["truth"]] != [r["fuel_kg"] for r in records["plain"]]
