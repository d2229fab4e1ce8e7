"""The library of optional physical effects (one module per effect, registered explicitly in ``REGISTRY``).

The baseline model (linear elastic, small strain, rigid indentor, Coulomb friction, no damage) needs no
effect. Effects are added here one module at a time; until one is registered, asking for it is an error.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

REGISTRY: dict[str, Any] = {}


def validate_effects(effects: Iterable[Any]) -> None:
    """Raise ``ValueError`` for an effect that is not in the registry."""
    for effect in effects:
        if effect.name not in REGISTRY:
            known = ", ".join(sorted(REGISTRY)) or "none registered yet"
            raise ValueError(f"ModelConfig.effects: unknown effect {effect.name!r}; known effects: {known}")
