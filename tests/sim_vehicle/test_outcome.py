"""evaluate() on synthetic trajectories: each landed condition, alone, decides the verdict."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sim_vehicle.outcome import Trajectory, evaluate, glide_slope_margins_m
from sim_vehicle.scenario import load_scenario

SCENARIO = load_scenario()
VEHICLE = SCENARIO.vehicle
MISSION = SCENARIO.mission
TAN = np.tan(MISSION.glide_slope_rad)
ZF = MISSION.zf_m
N = MISSION.steps  # 500 samples of 0.1 s


def perfect() -> Trajectory:
    """A vertical descent from 1000 m to zf at tf, ending at rest, thrust well inside the box."""
    t = np.arange(N + 1) * MISSION.dt_s
    s = t / MISSION.tf_s
    rz = ZF + (1000.0 - ZF) * (1.0 - s) ** 2
    vz = -2.0 * (1000.0 - ZF) * (1.0 - s) / MISSION.tf_s
    r = np.column_stack([np.zeros_like(t), rz])
    v = np.column_stack([np.zeros_like(t), vz])
    mass = VEHICLE.wet_mass_kg - 80.0 * t
    force = np.tile([0.0, 2.0e5], (N, 1))
    return Trajectory(t, r, v, mass, force)


def _with(tr: Trajectory, **arrays: np.ndarray) -> Trajectory:
    return replace(tr, **{k: np.array(v, dtype=float) for k, v in arrays.items()})


def test_perfect_landing() -> None:
    out = evaluate(perfect(), VEHICLE, MISSION)
    assert out.landed
    assert not out.crashed
    assert not out.below_floor
    assert not out.cone_violated
    assert not out.box_violated
    assert out.miss_m == pytest.approx(0.0, abs=1e-12)
    assert out.touchdown_speed_m_s == pytest.approx(0.0, abs=1e-12)
    assert out.fuel_kg == pytest.approx(80.0 * MISSION.tf_s)
    assert out.t_end_s == pytest.approx(MISSION.tf_s)
    assert out.max_abs_fz_n == 2.0e5
    assert out.fx_saturated_s == 0.0
    assert out.fz_saturated_s == 0.0
    assert out.min_glide_slope_margin_m == pytest.approx(0.0, abs=1e-9)  # touches the apex


def test_below_floor_before_tf() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    r[250, 1] = ZF - 0.2  # 0.3 m: above ground, inside the cone tolerance, below the floor
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert out.below_floor
    assert not out.crashed
    assert not out.cone_violated
    assert not out.landed


def test_dip_within_floor_tolerance_still_lands() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    r[250, 1] = ZF - 0.05
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert not out.below_floor
    assert out.landed


def test_floor_is_not_checked_at_tf() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    r[-1, 1] = ZF - 0.2
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert not out.below_floor
    assert out.miss_m == pytest.approx(0.2)
    assert out.landed


def test_miss_over_one_metre() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    r[-1, 1] = ZF + 1.5  # above the target: inside the cone, miss 1.5 m
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert out.miss_m == pytest.approx(1.5)
    assert not out.cone_violated
    assert not out.below_floor
    assert not out.landed


def test_miss_just_under_one_metre_lands() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    r[-1, 1] = ZF + 0.99
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert out.landed


def test_touchdown_speed_over_one() -> None:
    tr = perfect()
    v = tr.v_m_s.copy()
    v[-1] = [0.9, -1.2]
    out = evaluate(_with(tr, v_m_s=v), VEHICLE, MISSION)
    assert out.touchdown_speed_m_s == pytest.approx(1.5)
    assert (out.vx_f_m_s, out.vz_f_m_s) == (0.9, -1.2)
    assert out.miss_m == pytest.approx(0.0, abs=1e-12)
    assert not out.landed


def test_touchdown_speed_under_one_lands() -> None:
    tr = perfect()
    v = tr.v_m_s.copy()
    v[-1] = [0.6, -0.7]
    assert evaluate(_with(tr, v_m_s=v), VEHICLE, MISSION).landed


@pytest.mark.parametrize(("margin", "landed"), [(-0.6, False), (-0.4, True), (-50.0, False)])
def test_cone_margin_at_one_sample(margin: float, landed: bool) -> None:
    tr = perfect()
    r = tr.r_m.copy()
    k = 200
    r[k, 0] = TAN * (r[k, 1] - ZF) - margin  # rx chosen to give exactly this margin
    traj = _with(tr, r_m=r)
    assert glide_slope_margins_m(traj.r_m, MISSION)[k] == pytest.approx(margin, abs=1e-9)
    out = evaluate(traj, VEHICLE, MISSION)
    assert out.min_glide_slope_margin_m == pytest.approx(margin, abs=1e-9)
    assert out.cone_violated is (not landed)
    assert out.landed is landed


def test_cone_margin_uses_absolute_offset() -> None:
    tr = perfect()
    r = tr.r_m.copy()
    k = 100
    r[k, 0] = -(TAN * (r[k, 1] - ZF) + 3.0)  # left of the cone
    out = evaluate(_with(tr, r_m=r), VEHICLE, MISSION)
    assert out.min_glide_slope_margin_m == pytest.approx(-3.0, abs=1e-9)
    assert out.cone_violated
    assert not out.landed


@pytest.mark.parametrize("axis", [0, 1])
def test_thrust_outside_box(axis: int) -> None:
    tr = perfect()
    f = tr.force_n.copy()
    limit = (VEHICLE.fx_max_n, VEHICLE.fz_max_n)[axis]
    f[123, axis] = -1.01 * limit
    out = evaluate(_with(tr, force_n=f), VEHICLE, MISSION)
    assert out.box_violated
    assert (out.max_abs_fx_n, out.max_abs_fz_n)[axis] == pytest.approx(1.01 * limit)
    assert not out.landed


def test_thrust_at_box_edge_is_allowed_and_counts_as_saturated() -> None:
    tr = perfect()
    f = tr.force_n.copy()
    f[:10, 1] = VEHICLE.fz_max_n
    f[20:25, 0] = -VEHICLE.fx_max_n * 0.995
    out = evaluate(_with(tr, force_n=f), VEHICLE, MISSION)
    assert not out.box_violated
    assert out.landed
    assert out.fz_saturated_s == pytest.approx(1.0)
    assert out.fx_saturated_s == pytest.approx(0.5)


def test_ground_contact_is_a_crash() -> None:
    tr = perfect()
    k = 300
    # cut the trajectory at ground contact, as the closed loop does
    r = tr.r_m[: k + 1].copy()
    r[-1] = [0.0, -0.5]
    short = Trajectory(tr.t_s[: k + 1], r, tr.v_m_s[: k + 1], tr.mass_kg[: k + 1], tr.force_n[:k])
    out = evaluate(short, VEHICLE, MISSION)
    assert out.crashed
    assert out.below_floor
    assert out.t_end_s == pytest.approx(k * MISSION.dt_s)
    assert not out.landed


def test_not_reaching_tf_does_not_land() -> None:
    """Stopping early at the target, at rest, is not a landing at tf."""
    tr = perfect()
    k = 499
    r = tr.r_m[: k + 1].copy()
    v = tr.v_m_s[: k + 1].copy()
    r[-1] = [0.0, ZF]
    v[-1] = [0.0, 0.0]
    early = Trajectory(tr.t_s[: k + 1], r, v, tr.mass_kg[: k + 1], tr.force_n[:k])
    out = evaluate(early, VEHICLE, MISSION)
    assert out.miss_m == pytest.approx(0.0, abs=1e-12)
    assert not out.landed
