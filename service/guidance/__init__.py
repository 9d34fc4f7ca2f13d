"""Guidance laws (pure cores): no I/O, no clocks, no logging.

Laws are selected by name through :func:`make_law`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pdg_errors import ConfigError, UnknownLawError
from service.guidance.cone_filter import ConeFilter, CriticCone, Filtered, ZemZevCone
from service.guidance.convex import Convex  # receding-horizon SOCP; needs the convex extra
from service.guidance.critic import Critic
from service.guidance.law import GuidanceLaw
from service.guidance.paper_critic import PaperCritic
from service.guidance.zemzev import ZemZev

LAWS: dict[str, type] = {
    law.name: law for law in (PaperCritic, Critic, CriticCone, ZemZev, ZemZevCone, Convex)
}
DEFAULT_LAW = CriticCone.name
"""The project's default: its own critic behind the glide-slope safety filter."""


def make_law(name: str, **params: Any) -> GuidanceLaw:
    """Build the law registered under ``name`` with optional parameter overrides; a parameter
    the law does not have, or a value it refuses, is a :class:`ConfigError` ``law_params``.

    A law behind the glide-slope filter (``critic-cone``, ``zemzev-cone``) takes its inner
    law's parameters as a table ``inner`` and the filter's as a table ``cone``, e.g.
    ``{"inner": {"braking_gate": 0.7}, "cone": {"alpha_per_s": 2.0}}``; a key that is neither
    is the inner law's, so ``{"adapt": false}`` freezes the critic behind the filter.
    """
    try:
        cls = LAWS[name]
    except KeyError:
        raise UnknownLawError(f"unknown law {name!r}; choose one of {sorted(LAWS)}") from None
    try:
        if issubclass(cls, Filtered):
            params = _filtered_params(cls, params)
        law: GuidanceLaw = cls(**params)
    except (TypeError, ValueError) as err:
        raise ConfigError("law_params", f"{name}: {err}") from None
    return law


def _filtered_params(cls: type[Filtered], params: dict[str, Any]) -> dict[str, Any]:
    """``inner`` and ``cone`` given as tables built into the inner law and the filter; any
    other key is the inner law's (``{"adapt": false}`` is ``{"inner": {"adapt": false}}``)."""
    out: dict[str, Any] = {key: params[key] for key in ("inner", "cone") if key in params}
    loose = {key: value for key, value in params.items() if key not in ("inner", "cone")}
    inner = out.get("inner")
    if inner is not None and not isinstance(inner, Mapping):
        raise TypeError("inner must be a table of the inner law's parameters")
    if loose or inner is not None:
        out["inner"] = type(cls().inner)(**{**(inner or {}), **loose})
    cone = out.get("cone")
    if isinstance(cone, Mapping):
        out["cone"] = ConeFilter(**cone)
    elif cone is not None:
        raise TypeError("cone must be a table of the filter's parameters")
    return out


__all__ = ["DEFAULT_LAW", "LAWS", "GuidanceLaw", "make_law"]
