"""The law registry: laws by name, parameter overrides, and the filtered laws' nested tables."""

from __future__ import annotations

import pytest

from pdg_errors import ConfigError, UnknownLawError
from service.guidance import LAWS, make_law
from service.guidance.cone_filter import ConeFilter, CriticCone, ZemZevCone
from service.guidance.critic import Critic
from service.guidance.zemzev import ZemZev


@pytest.mark.timeout(10)
def test_every_registered_law_builds_by_name() -> None:
    for name, cls in LAWS.items():
        assert isinstance(make_law(name), cls)


@pytest.mark.timeout(10)
def test_a_filtered_law_takes_its_inner_law_and_filter_as_tables() -> None:
    law = make_law("critic-cone", inner={"braking_gate": 0.7}, cone={"alpha_per_s": 2.0})
    assert law == CriticCone(inner=Critic(braking_gate=0.7), cone=ConeFilter(alpha_per_s=2.0))
    assert make_law("zemzev-cone", inner={"t_go_floor_s": 0.3}) == ZemZevCone(
        inner=ZemZev(t_go_floor_s=0.3)
    )


@pytest.mark.timeout(10)
def test_a_loose_key_of_a_filtered_law_is_its_inner_laws() -> None:
    assert make_law("critic-cone", adapt=False) == CriticCone(inner=Critic(adapt=False))
    assert make_law("critic-cone", adapt=False, inner={"gain": 0.1}) == CriticCone(
        inner=Critic(adapt=False, gain=0.1)
    )
    assert make_law("critic-cone").inner == Critic(adapt=True)


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    ("name", "params", "words"),
    [
        ("critic", {"nope": 1}, "nope"),
        ("critic-cone", {"inner": {"nope": 1}}, "nope"),
        ("critic-cone", {"nope": 1}, "nope"),
        ("critic-cone", {"cone": {"slack": 1}}, "slack"),
        ("critic-cone", {"inner": 3}, "inner must be a table"),
        ("zemzev-cone", {"cone": "wide"}, "cone must be a table"),
    ],
)
def test_a_bad_parameter_is_a_config_error_naming_it(
    name: str, params: dict[str, object], words: str
) -> None:
    with pytest.raises(ConfigError, match=words) as caught:
        make_law(name, **params)
    assert caught.value.field == "law_params"


@pytest.mark.timeout(10)
def test_an_unknown_law_names_the_choices() -> None:
    with pytest.raises(UnknownLawError, match="critic-cone"):
        make_law("nope")
