"""Guidance laws (pure cores): no I/O, no clocks, no logging.

Laws are selected by name through :func:`make_law`.
"""

from __future__ import annotations

from typing import Any

from pdg_errors import ConfigError, UnknownLawError
from service.guidance.cone_filter import CriticCone, ZemZevCone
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
    the law does not have, or a value it refuses, is a :class:`ConfigError` ``law_params``."""
    try:
        cls = LAWS[name]
    except KeyError:
        raise UnknownLawError(f"unknown law {name!r}; choose one of {sorted(LAWS)}") from None
    try:
        law: GuidanceLaw = cls(**params)
    except (TypeError, ValueError) as err:
        raise ConfigError("law_params", f"{name}: {err}") from None
    return law


__all__ = ["DEFAULT_LAW", "LAWS", "GuidanceLaw", "make_law"]
