"""Every registered law returns a finite command inside the thrust box for any finite state."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pdg_errors import UnknownLawError
from service.guidance import LAWS, make_law
from service.guidance.problem import GuidanceProblem, Observation
from sim_vehicle.closed_loop import guidance_problem
from sim_vehicle.scenario import load_scenario

_SCENARIO = load_scenario()
PROBLEM: GuidanceProblem = guidance_problem(_SCENARIO.vehicle, _SCENARIO.mission)
TF = PROBLEM.tf_s
DRY = PROBLEM.dry_mass_kg
WET = _SCENARIO.vehicle.wet_mass_kg
LIMIT = 1e5

component = st.floats(-LIMIT, LIMIT, allow_nan=False, allow_infinity=False)
mass = st.floats(DRY, WET)
time_s = st.one_of(
    st.floats(0.0, TF),
    st.floats(TF - 1e-3, TF),
    st.sampled_from([0.0, TF, TF - 1e-12, TF - 0.05, TF - 0.1]),
)
time_step = st.one_of(st.floats(1e-6, 2.0), st.sampled_from([0.1, 1e-9]))


@st.composite
def observations(draw: st.DrawFn, t_s: float | None = None) -> Observation:
    t = draw(time_s) if t_s is None else t_s
    r = np.array([draw(component), draw(component)])
    v = np.array([draw(component), draw(component)])
    return Observation(t, r, v, draw(mass))


@st.composite
def observation_sequences(draw: st.DrawFn) -> list[Observation]:
    """Two to four observations with non-decreasing stamps, capped at tf."""
    first = draw(observations())
    seq = [first]
    t = first.t_s
    for _ in range(draw(st.integers(1, 3))):
        t = min(t + draw(time_step), TF)
        seq.append(draw(observations(t_s=t)))
    return seq


def _assert_in_box(force: np.ndarray) -> None:
    force = np.asarray(force, dtype=float)
    assert force.shape == (2,)
    assert np.all(np.isfinite(force)), force
    assert abs(force[0]) <= PROBLEM.fx_max_n, force
    assert abs(force[1]) <= PROBLEM.fz_max_n, force


def test_registry_names() -> None:
    assert set(LAWS) == {
        "paper-critic", "critic", "critic-cone", "zemzev", "zemzev-cone", "convex"
    }  # fmt: skip
    for name in LAWS:
        assert make_law(name).name == name
    with pytest.raises(UnknownLawError):
        make_law("no-such-law")


@pytest.mark.parametrize("name", sorted(LAWS))
@settings(max_examples=300, deadline=None)
@given(obs=observations())
def test_first_command_is_finite_and_in_box(name: str, obs: Observation) -> None:
    law = make_law(name)
    state = law.reset(PROBLEM, obs)
    _, force, _ = law.step(state, obs, PROBLEM)
    _assert_in_box(force)


@pytest.mark.parametrize("name", sorted(LAWS))
@settings(max_examples=300, deadline=None)
@given(seq=observation_sequences())
def test_later_commands_are_finite_and_in_box(name: str, seq: list[Observation]) -> None:
    """Steps after the first run the learning and disturbance-estimation paths."""
    law = make_law(name)
    state = law.reset(PROBLEM, seq[0])
    for obs in seq:
        state, force, _ = law.step(state, obs, PROBLEM)
        _assert_in_box(force)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_flight_like_sequence_is_in_box(name: str) -> None:
    """A deterministic flight-like sequence from a paper IC, stepped to tf."""
    law = make_law(name)
    r = np.array([1000.0, 1500.0])
    v = np.array([100.0, -75.0])
    m = WET
    obs = Observation(0.0, r.copy(), v.copy(), m)
    state = law.reset(PROBLEM, obs)
    for k in range(501):
        obs = Observation(min(0.1 * k, TF), r.copy(), v.copy(), m)
        state, force, _ = law.step(state, obs, PROBLEM)
        _assert_in_box(force)
        r = r + 0.1 * v
        v = v + 0.1 * (np.asarray(force) / m + PROBLEM.gravity_vector_m_s2)
        m = max(m - 0.1 * float(np.hypot(*force)) / PROBLEM.exhaust_velocity_m_s, DRY)
