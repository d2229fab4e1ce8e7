"""The library of optional physical effects: the built-in ones, one module each, and plug-ins installed
under the entry-point group ``targetmotion.effects``.

The baseline model (linear elastic, small strain, rigid flat indentor, Coulomb friction 0.1, bonded
support, no damage) needs no effect. ``ModelConfig(effects=[{"name": ..., "params": {...}}])`` or
``targetmotion simulate --effect NAME:key=value,...`` switches one on; ``targetmotion effects --json`` lists
them. Each effect declares its parameters (units, bounds, default, and the baseline value at which it
reduces exactly to the baseline model) and writes its settings into ``Physics`` (``resolve_physics``),
which is all that the core (``fem.ramp`` and its step solvers) reads. ``registry()`` is every effect by name, plug-ins included; a plug-in
is an ``Effect`` subclass named by an entry point (``my_effect = "my_package.module:MyEffect"``), and one that
fails to load, or takes a built-in's name, is an error naming the entry point.

>>> from fem.params import ModelConfig, PhantomParams
>>> sorted(registry())[:3]
['contact_friction', 'gravity', 'indentor_edge']
>>> resolve_physics(PhantomParams(), ModelConfig(effects=[{"name": "contact_friction", "params": {"law": "bonded"}}])).friction
inf
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from importlib.metadata import entry_points
from typing import Any

from fem.effects.base import COSTS, DiagnosisGrid, Effect, Parameter, Physics
from fem.effects.contact_friction import ContactFriction
from fem.effects.gravity import Gravity
from fem.effects.indentor_edge import IndentorEdge
from fem.effects.interface_slip import InterfaceSlip
from fem.effects.large_deformation import LargeDeformation
from fem.effects.near_incompressible import NearIncompressible
from fem.effects.rupture import Rupture
from fem.effects.support_condition import SupportCondition
from fem.effects.viscoelastic import Viscoelastic
from fem.physics import RampEvent

ENTRY_POINT_GROUP = "targetmotion.effects"
BUILT_IN: dict[str, type[Effect]] = {
    e.name: e
    for e in (LargeDeformation, NearIncompressible, ContactFriction, SupportCondition, Rupture, Viscoelastic, InterfaceSlip, Gravity,
              IndentorEdge)
}
_REGISTRY: dict[str, type[Effect]] | None = None

__all__ = ["BUILT_IN", "COSTS", "ENTRY_POINT_GROUP", "DiagnosisGrid", "Effect", "Parameter", "Physics", "RampEvent", "describe_effects",
           "plugin_versions", "registry", "resolve_physics", "validate_effects"]


def registry() -> Mapping[str, type[Effect]]:
    """Every effect by name: the built-ins, then the installed plug-ins (found once per process)."""
    global _REGISTRY
    if _REGISTRY is None:
        found = dict(BUILT_IN)
        for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
            found[ep.name] = _plugin(ep, found)
        _REGISTRY = found
    return _REGISTRY


def _plugin(ep: Any, known: Mapping[str, type[Effect]]) -> type[Effect]:
    """The ``Effect`` class an entry point names, checked as an effect; its version from its distribution."""
    where = f"effect plug-in {ep.name!r} ({ep.value}, entry-point group {ENTRY_POINT_GROUP})"
    try:
        cls = ep.load()
    except Exception as exc:  # a broken plug-in must name itself, not break every command with a traceback
        raise ValueError(f"{where}: cannot be loaded: {type(exc).__name__}: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, Effect)):
        raise ValueError(f"{where}: is {cls!r}; expected a subclass of fem.effects.Effect")
    if getattr(cls, "name", None) != ep.name:
        raise ValueError(f"{where}: the class's name is {getattr(cls, 'name', None)!r}; the entry point's name must be the effect's name")
    if ep.name in known:
        raise ValueError(f"{where}: {ep.name!r} is already an effect ({known[ep.name].source}); choose another name")
    try:
        problems = cls.declaration_problems()
    except Exception as exc:  # a declaration too broken to check still names its entry point
        problems = [f"its declarations cannot be read: {type(exc).__name__}: {exc}"]
    if problems:
        raise ValueError(f"{where}: {problems[0]}")
    dist = getattr(ep, "dist", None)
    cls.source = dist.name if dist is not None else ep.value.split(":")[0]
    cls.version = dist.version if dist is not None else "unknown"
    return cls


def _lookup(name: str) -> type[Effect]:
    if name in BUILT_IN:  # a built-in never waits on (or fails with) the plug-ins' discovery
        return BUILT_IN[name]
    effects = registry()
    if name not in effects:
        raise ValueError(f"ModelConfig.effects: unknown effect {name!r}; known effects: {', '.join(sorted(effects))}")
    return effects[name]


def validate_effects(effects: Iterable[Any], config: Any) -> None:
    """Raise ``ValueError`` for an unknown effect, a bad parameter, a repeated effect, or one whose
    ``conflicts`` names a reason (``config``: the ``fem.params.ModelConfig`` they belong to)."""
    effects = list(effects)
    names = tuple(e.name for e in effects)
    for e in effects:
        _lookup(e.name).resolve(e.params)
    for name in set(names):
        if names.count(name) > 1:
            raise ValueError(f"ModelConfig.effects: {name!r} is given {names.count(name)} times; give it once with all its parameters")
    for e in effects:
        problems = _lookup(e.name).conflicts(config, names)
        if problems:
            raise ValueError(f"ModelConfig.effects: {problems[0]}")


def resolve_physics(params: Any, config: Any) -> Physics:
    """The baseline physics of ``params`` (``fem.params.PhantomParams``) under ``config`` (``ModelConfig``) with
    every enabled effect applied, in order."""
    physics = Physics(phantom=params, friction=float("inf") if config.friction == "bonded" else float(config.friction))
    for e in config.effects:
        effect = _lookup(e.name)
        physics = effect.apply(physics, effect.resolve(e.params))
    return physics


def plugin_versions(config: Any) -> dict[str, str]:
    """The plug-in effects ``config`` switches on, with their versions (built-ins are keyed by the model's)."""
    return {e.name: str(_lookup(e.name).version) for e in config.effects if e.name not in BUILT_IN}


def describe_effects() -> list[dict[str, Any]]:
    """Every effect, plug-ins included, as a JSON-ready description (``targetmotion effects --json``)."""
    return [effect.describe() for effect in registry().values()]
