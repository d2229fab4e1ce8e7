"""The library of optional physical effects: one module per effect, registered explicitly in ``REGISTRY``.

The baseline model (linear elastic, small strain, rigid flat indentor, Coulomb friction 0.1, bonded
support, no damage) needs no effect. ``ModelConfig(effects=[{"name": ..., "params": {...}}])`` or
``targetmotion simulate --effect NAME:key=value,...`` switches one on; ``targetmotion effects --json`` lists
them. Each effect declares its parameters (units, bounds, default, and the baseline value at which it
reduces exactly to the baseline model) and writes its settings into ``Physics`` (``resolve_physics``),
which is all that ``fem.model`` reads.

>>> sorted(REGISTRY)[:3]
['contact_friction', 'gravity', 'indentor_edge']
>>> resolve_physics(PhantomParams(), ModelConfig(effects=[{"name": "contact_friction", "params": {"law": "bonded"}}])).friction
inf
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fem.effects.base import Effect, Parameter, Physics
from fem.effects.contact_friction import ContactFriction
from fem.effects.gravity import Gravity
from fem.effects.indentor_edge import IndentorEdge
from fem.effects.interface_slip import InterfaceSlip
from fem.effects.large_deformation import LargeDeformation
from fem.effects.near_incompressible import NearIncompressible
from fem.effects.rupture import Rupture
from fem.effects.support_condition import SupportCondition
from fem.effects.viscoelastic import Viscoelastic
from fem.params import ModelConfig, PhantomParams

REGISTRY: dict[str, type[Effect]] = {
    e.name: e
    for e in (LargeDeformation, NearIncompressible, ContactFriction, SupportCondition, Rupture, Viscoelastic, InterfaceSlip, Gravity,
              IndentorEdge)
}

__all__ = ["REGISTRY", "Effect", "Parameter", "Physics", "describe_effects", "resolve_physics", "validate_effects"]


def _lookup(name: str) -> type[Effect]:
    if name not in REGISTRY:
        raise ValueError(f"ModelConfig.effects: unknown effect {name!r}; known effects: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name]


def validate_effects(effects: Iterable[Any]) -> None:
    """Raise ``ValueError`` for an unknown effect, a bad parameter, a repeated or an incompatible effect."""
    effects = list(effects)
    names = [e.name for e in effects]
    for e in effects:
        _lookup(e.name).resolve(e.params)
    for name in set(names):
        if names.count(name) > 1:
            raise ValueError(f"ModelConfig.effects: {name!r} is given {names.count(name)} times; give it once with all its parameters")
    for e in effects:
        for other, why in _lookup(e.name).incompatible.items():
            if other in names:
                raise ValueError(f"ModelConfig.effects: {e.name!r} cannot be combined with {other!r}: {why}")


def resolve_physics(params: PhantomParams, config: ModelConfig) -> Physics:
    """The baseline physics of ``params`` under ``config`` with every enabled effect applied, in order."""
    physics = Physics(phantom=params, friction=float("inf") if config.friction == "bonded" else float(config.friction))
    for e in config.effects:
        effect = _lookup(e.name)
        if effect is ContactFriction and config.friction != ModelConfig().friction:
            raise ValueError(
                f"ModelConfig: friction {config.friction!r} and the 'contact_friction' effect both set the contact law; "
                "give it in one place"
            )
        physics = effect.apply(physics, effect.resolve(e.params))
    return physics


def describe_effects() -> list[dict[str, Any]]:
    """Every registered effect as a JSON-ready description (``targetmotion effects --json``)."""
    return [REGISTRY[name].describe() for name in REGISTRY]
