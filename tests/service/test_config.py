"""The service's TOML config: which law flies which vehicle, and every bad entry refused with
its field named, law parameters included, before any vehicle connects."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from pdg_errors import ConfigError
from service.config import LawRule, ServiceConfig, load_service_config, parse_service_config
from service.guidance import DEFAULT_LAW, LAWS

pytestmark = pytest.mark.timeout(30)

GOOD = """\
[service]
default_law = "critic"
default_params = { gain = 0.04 }
heartbeat_s = 0.5

[[service.vehicles]]
match = "test-*"
law = "zemzev"
params = { t_go_floor_s = 0.1 }

[[service.vehicles]]
match = "test-special"
law = "convex"

[[service.vehicles]]
match = "lander-c?-0[0-4]"
law = "critic"
params = { braking_gate = 0.7 }
"""


def parse(text: str, source: str = "svc.toml") -> ServiceConfig:
    return parse_service_config(tomllib.loads(text), source)


def test_no_file_gives_the_defaults() -> None:
    config = load_service_config(None)
    assert config == ServiceConfig()
    assert config.default_law == DEFAULT_LAW
    assert config.heartbeat_s == 1.0
    assert config.law_for("anyone") == (DEFAULT_LAW, {})


def test_an_empty_document_gives_the_defaults() -> None:
    assert parse("") == ServiceConfig()
    assert parse("[service]\n") == ServiceConfig()


def test_a_full_config_is_read_field_by_field() -> None:
    config = parse(GOOD)
    assert config.default_law == "critic"
    assert config.default_params == {"gain": 0.04}
    assert config.heartbeat_s == 0.5
    assert isinstance(config.heartbeat_s, float)
    assert config.rules == (
        LawRule("test-*", "zemzev", {"t_go_floor_s": 0.1}),
        LawRule("test-special", "convex", {}),
        LawRule("lander-c?-0[0-4]", "critic", {"braking_gate": 0.7}),
    )


def test_an_integer_heartbeat_is_a_float() -> None:
    config = parse("[service]\nheartbeat_s = 2\n")
    assert config.heartbeat_s == 2.0
    assert isinstance(config.heartbeat_s, float)


@pytest.mark.parametrize(
    ("vehicle", "law", "params"),
    [
        ("test-1", "zemzev", {"t_go_floor_s": 0.1}),
        ("test-special", "zemzev", {"t_go_floor_s": 0.1}),  # the first match wins
        ("lander-c1-03", "critic", {"braking_gate": 0.7}),
        ("lander-c1-05", "critic", {"gain": 0.04}),  # no rule: the defaults
        ("Test-1", "critic", {"gain": 0.04}),  # globs are case-sensitive
        ("lander-c12-03", "critic", {"gain": 0.04}),  # ? is one character
    ],
)
def test_rules_match_in_file_order_then_the_default(
    vehicle: str, law: str, params: dict[str, Any]
) -> None:
    assert parse(GOOD).law_for(vehicle) == (law, params)


def test_rule_order_decides_between_overlapping_globs() -> None:
    specific_first = ServiceConfig(
        rules=(LawRule("test-special", "convex"), LawRule("test-*", "zemzev"))
    )
    assert specific_first.law_for("test-special") == ("convex", {})
    assert specific_first.law_for("test-other") == ("zemzev", {})


BAD = {
    "unknown-section": ("[services]\n", "services"),
    "service-not-a-table": ("service = 1\n", "service"),
    "unknown-service-field": ("[service]\nlaw = 'critic'\n", "service.law"),
    "unknown-default-law": ("[service]\ndefault_law = 'pid'\n", "service.default_law"),
    "default-law-not-a-string": ("[service]\ndefault_law = 3\n", "service.default_law"),
    "default-params-not-a-table": (
        "[service]\ndefault_params = [1]\n",
        "service.default_params",
    ),
    "unknown-default-gain": (
        "[service]\ndefault_params = { nope = 1 }\n",
        "service.default_params",
    ),
    "default-gain-of-another-law": (  # zemzev has no critic gain
        "[service]\ndefault_law = 'zemzev'\ndefault_params = { gain = 0.05 }\n",
        "service.default_params",
    ),
    "refused-default-gain-value": (
        "[service]\ndefault_law = 'critic'\ndefault_params = { braking_gate = 2.0 }\n",
        "service.default_params",
    ),
    "zero-heartbeat": ("[service]\nheartbeat_s = 0\n", "service.heartbeat_s"),
    "negative-heartbeat": ("[service]\nheartbeat_s = -1.0\n", "service.heartbeat_s"),
    "nan-heartbeat": ("[service]\nheartbeat_s = nan\n", "service.heartbeat_s"),
    "infinite-heartbeat": ("[service]\nheartbeat_s = inf\n", "service.heartbeat_s"),
    "bool-heartbeat": ("[service]\nheartbeat_s = true\n", "service.heartbeat_s"),
    "string-heartbeat": ("[service]\nheartbeat_s = '1'\n", "service.heartbeat_s"),
    "vehicles-not-an-array": ("[service]\nvehicles = 1\n", "service.vehicles"),
    "rule-not-a-table": ("[service]\nvehicles = [1]\n", "service.vehicles[0]"),
    "unknown-rule-field": (
        "[[service.vehicles]]\nmatch = '*'\nlaw = 'zemzev'\ngain = 1\n",
        "service.vehicles[0].gain",
    ),
    "rule-without-match": ("[[service.vehicles]]\nlaw = 'zemzev'\n", "service.vehicles[0].match"),
    "rule-match-not-a-string": (
        "[[service.vehicles]]\nmatch = 1\nlaw = 'zemzev'\n",
        "service.vehicles[0].match",
    ),
    "rule-without-law": ("[[service.vehicles]]\nmatch = '*'\n", "service.vehicles[0].law"),
    "rule-unknown-law": (
        "[[service.vehicles]]\nmatch = '*'\nlaw = 'pid'\n",
        "service.vehicles[0].law",
    ),
    "rule-params-not-a-table": (
        "[[service.vehicles]]\nmatch = '*'\nlaw = 'zemzev'\nparams = 1\n",
        "service.vehicles[0].params",
    ),
    "second-rule-unknown-gain": (
        "[[service.vehicles]]\nmatch = 'a'\nlaw = 'zemzev'\n"
        "[[service.vehicles]]\nmatch = 'b'\nlaw = 'critic'\nparams = { nope = 1 }\n",
        "service.vehicles[1].params",
    ),
    "rule-refused-gain-value": (
        "[[service.vehicles]]\nmatch = '*'\nlaw = 'convex'\nparams = { nodes = 1 }\n",
        "service.vehicles[0].params",
    ),
}


@pytest.mark.parametrize(("text", "field"), list(BAD.values()), ids=list(BAD))
def test_a_bad_entry_is_refused_with_its_field_and_source(text: str, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse(text, "bad.toml")
    err = info.value
    assert err.field == field
    assert err.source == "bad.toml"
    assert err.message
    assert str(err) == f"bad.toml: {field}: {err.message}"


def test_an_unknown_gain_names_the_gain_and_the_law() -> None:
    with pytest.raises(ConfigError) as info:
        parse("[[service.vehicles]]\nmatch = '*'\nlaw = 'critic'\nparams = { nope = 1 }\n")
    assert "nope" in info.value.message
    assert "critic" in info.value.message


def test_an_unknown_law_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError) as info:
        parse("[service]\ndefault_law = 'pid'\n")
    assert all(name in info.value.message for name in LAWS)


def test_every_law_loads_with_no_params_and_with_valid_ones() -> None:
    text = "".join(
        f"[[service.vehicles]]\nmatch = '{name}-*'\nlaw = '{name}'\n" for name in sorted(LAWS)
    )
    text += (
        "[[service.vehicles]]\nmatch = 'x'\nlaw = 'critic'\n"
        "params = { braking_gate = 0.6, gate_switch_s = 0.5, r_weights = [0.4, 0.9] }\n"
    )
    config = parse(text)
    assert [r.law for r in config.rules] == [*sorted(LAWS), "critic"]
    assert config.law_for("x") == (
        "critic",
        {"braking_gate": 0.6, "gate_switch_s": 0.5, "r_weights": [0.4, 0.9]},
    )


def test_a_file_is_loaded_and_named_in_its_errors(tmp_path: Path) -> None:
    path = tmp_path / "service.toml"
    path.write_text(GOOD)
    assert load_service_config(path) == parse(GOOD)
    path.write_text("[service]\ndefault_params = { nope = 1 }\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(path)
    assert (info.value.field, info.value.source) == ("service.default_params", str(path))


def test_an_unreadable_file_and_bad_toml_are_config_errors(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    with pytest.raises(ConfigError) as info:
        load_service_config(missing)
    assert (info.value.field, info.value.source) == ("file", str(missing))
    with pytest.raises(ConfigError) as info:
        load_service_config(tmp_path)  # a folder, unreadable as a file even for root
    assert info.value.field == "file"
    broken = tmp_path / "broken.toml"
    broken.write_text("[service\n")
    with pytest.raises(ConfigError) as info:
        load_service_config(broken)
    assert (info.value.field, info.value.source) == ("toml", str(broken))
