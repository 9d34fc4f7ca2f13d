"""Guidance service configuration (TOML): which law flies which vehicle.

[service]
default_law = "critic-cone"
heartbeat_s = 1.0

[[service.vehicles]]      # first match wins; ``match`` is a glob on the vehicle name
match = "test-*"
law = "zemzev"
params = {}

Each law is built with its params when the file loads, so an unknown gain or a refused value
is a ConfigError naming its field (``service.default_params``, ``service.vehicles[i].params``)
before any vehicle connects.
"""

from __future__ import annotations

import fnmatch
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pdg_errors import ConfigError
from service.guidance import DEFAULT_LAW, LAWS, make_law


@dataclass(frozen=True)
class LawRule:
    match: str
    law: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ServiceConfig:
    default_law: str = DEFAULT_LAW
    default_params: Mapping[str, Any] = field(default_factory=dict)
    heartbeat_s: float = 1.0
    rules: tuple[LawRule, ...] = ()

    def law_for(self, vehicle: str) -> tuple[str, Mapping[str, Any]]:
        for rule in self.rules:
            if fnmatch.fnmatchcase(vehicle, rule.match):
                return rule.law, rule.params
        return self.default_law, self.default_params


def _law_name(value: Any, field_name: str, source: str) -> str:
    if not isinstance(value, str) or value not in LAWS:
        raise ConfigError(
            field_name, f"unknown law {value!r}; choose one of {sorted(LAWS)}", source
        )
    return value


def _params(law: str, value: Any, field_name: str, source: str) -> Mapping[str, Any]:
    """``value`` as ``law``'s parameters, checked by building the law with them."""
    if not isinstance(value, Mapping):
        raise ConfigError(field_name, "must be a table", source)
    params = dict(value)
    try:
        make_law(law, **params)
    except ConfigError as err:
        raise ConfigError(field_name, err.message, source) from None
    return params


def parse_service_config(data: Mapping[str, Any], source: str = "<config>") -> ServiceConfig:
    for key in data:
        if key != "service":
            raise ConfigError(key, "unknown section; expected [service]", source)
    table = data.get("service", {})
    if not isinstance(table, Mapping):
        raise ConfigError("service", "must be a table [service]", source)
    known = {"default_law", "default_params", "heartbeat_s", "vehicles"}
    for key in table:
        if key not in known:
            raise ConfigError(f"service.{key}", f"unknown field; expected {sorted(known)}", source)
    default_law = _law_name(table.get("default_law", DEFAULT_LAW), "service.default_law", source)
    default_params = _params(
        default_law, table.get("default_params", {}), "service.default_params", source
    )
    heartbeat = table.get("heartbeat_s", 1.0)
    if (
        isinstance(heartbeat, bool)
        or not isinstance(heartbeat, int | float)
        or not 0 < heartbeat < math.inf
    ):
        raise ConfigError("service.heartbeat_s", "must be a positive finite number", source)
    vehicles = table.get("vehicles", [])
    if not isinstance(vehicles, list):
        raise ConfigError(
            "service.vehicles", "must be an array of tables [[service.vehicles]]", source
        )
    rules = []
    for i, rule in enumerate(vehicles):
        path = f"service.vehicles[{i}]"
        if not isinstance(rule, Mapping):
            raise ConfigError(path, "must be a table", source)
        for key in rule:
            if key not in ("match", "law", "params"):
                raise ConfigError(f"{path}.{key}", "unknown field", source)
        match = rule.get("match")
        if not isinstance(match, str):
            raise ConfigError(f"{path}.match", "must be a glob string", source)
        law = _law_name(rule.get("law"), f"{path}.law", source)
        rules.append(
            LawRule(match, law, _params(law, rule.get("params", {}), f"{path}.params", source))
        )
    return ServiceConfig(default_law, default_params, float(heartbeat), tuple(rules))


def load_service_config(path: Path | None) -> ServiceConfig:
    if path is None:
        return ServiceConfig()
    try:
        data = tomllib.loads(path.read_text())
    except OSError as err:
        raise ConfigError("file", f"cannot read: {err.strerror}", str(path)) from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError("toml", str(err), str(path)) from err
    return parse_service_config(data, str(path))
