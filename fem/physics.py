"""What one FE run simulates: the baseline's settings after every effect has been applied, and the extension
points through which an effect acts on the model.

Effects (``fem.effects``) write a ``Physics`` record; the core (``fem.model``, ``fem.ramp``, ``fem.body`` and
the two step solvers) reads it and never looks at an effect's name. The record has two parts: settings of the
core's own numerics, which the built-in effects choose (the contact law, the support, the gel's Poisson ratio,
the interface tie, the Prony series, the rim's fillet, finite strain), and the extension points that any
effect, a plug-in's included, fills:

- ``add_stiffness``: a weak-form term (for example a scikit-fem ``BilinearForm`` over a region or over named
  facets) added to the linear stiffness: a material law for a region, a spring, a boundary term;
- ``add_mesh_change``: a change of the meshed phantom before the body is built (its materials, its named
  facets: what a region of another material needs);
- ``add_preload``: a load applied before the indentor touches (as the phantom's weight is);
- ``add_event``: an event within the ramp (``fem.physics.RampEvent``; the skin's rupture is one);
- ``add_output``: an extra per-step output computed from the step's displacement field.

This module imports nothing of the package at run time, so that the effects and the parameters can both
depend on it without a cycle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: fem.params imports the effects, which import this module
    from fem.params import PhantomParams

DEFAULT_FRICTION = 0.1
"""The baseline's Coulomb coefficient between indentor and skin (the paper's value)."""


class RampEvent:
    """An event within the ramp (``Physics.add_event``): within the load step where ``excess`` of the state first
    rises above zero, Brent's method finds the face position where it reaches zero; there the tissue gives way, and from then
    on it carries the force ``after(force at the event)``, the face's position found instead of imposed (the rest
    of the indentor's travel is penetration). The skin's rupture is one (``fem.effects.rupture``)."""

    needs_strain: bool = False
    """Whether ``excess`` reads the skin's largest principal strain (then the ramp computes it at every state and
    reports it per step as ``effect_outputs["skin_strain"]``)."""

    def excess(self, force_n: float, strain: float) -> float:
        """How far past the event a state with indentor force ``force_n`` and skin strain ``strain`` is: negative
        before it, positive past it; it must grow with the indentation within a load step, and be negative at rest."""
        raise NotImplementedError

    def after(self, force_n: float) -> float:
        """The force the tissue carries after the event, given the force at it (the default: the same); between 0
        and that force."""
        return force_n

    def outputs(self, at_mm: float, force_n: float, strain: tuple[float, Any] | None) -> dict[str, Any]:
        """What the run reports of the event: where (the face position), the force there and, when it reads the
        strain, the strain and where it was largest."""
        return {}

    def check_preloaded(self, strain: float) -> None:
        """Refuse a set-up in which the event has happened before the indentor touches (under a preload)."""


@dataclass(frozen=True)
class Physics:
    """What the model simulates, after every effect has been applied to the baseline."""

    phantom: PhantomParams
    friction: float
    """Coulomb coefficient indentor/skin; ``0`` frictionless, ``inf`` bonded."""
    support_mode: str = "bonded"
    """How the supported part of the back face is held: ``bonded``, ``sliding`` (its normal component) or
    ``free`` (nothing held: an elastic foundation's springs, a stiffness term, then hold it)."""
    gel_poisson_ratio: float | None = None
    """Near-incompressible gel (mean-dilatation formulation); ``None``: the phantom's ratio, displacement form."""
    incompressible_scope: str = "gel"
    interface_shear_stiffness: float = math.inf
    """Tangential stiffness of the target/gel interface, N/mm per mm^2; ``inf`` bonded, ``0`` free sliding."""
    prony: tuple[tuple[float, float], ...] = ()
    """Gel relaxation: ``(g_i, tau_i s)`` pairs; the phantom's gel modulus is the relaxed one."""
    speed_mm_s: float = 2.0
    hold_s: float = 0.0
    large_deformation: bool = False
    """Finite strain: the Newton step solver with the neo-Hookean material (``fem.newton``)."""
    indentor_edge_radius_mm: float = 0.0
    """The indentor rim's fillet radius (``0``: the sharp flat punch)."""
    stiffness_terms: tuple[tuple[str, Callable[..., Any]], ...] = ()
    """Extra linear weak-form terms, ``(effect, term)``: ``term(pm, basis, physics)`` returns the
    ``(3 N, 3 N)`` sparse matrix (DOFs interleaved ``3 s + i`` over ``basis``' ``N`` scalar DOFs, as
    ``skfem.ElementVector`` numbers them) added to the stiffness before the support's reduction; ``pm`` is
    the ``fem.mesh.PhantomMesh`` (materials, named facets, geometry). Under finite strain the Newton solver
    adds them to its residual and tangent as linear springs. Added with ``add_stiffness``."""
    mesh_changes: tuple[tuple[str, Callable[..., Any]], ...] = ()
    """``(effect, change)``: ``change(pm, physics)`` returns the ``PhantomMesh`` to build the body on (the same
    vertices and elements; materials or named facets changed). Added with ``add_mesh_change``."""
    preloads: tuple[tuple[str, Callable[..., Any]], ...] = ()
    """``(effect, load)``: ``load(pm, basis, physics)`` returns the full-space nodal load (``3 N``, interleaved)
    applied, in order, before the indentation. Added with ``add_preload``."""
    events: tuple[tuple[str, Any], ...] = ()
    """``(effect, event)``: ``fem.physics.RampEvent`` objects the ramp watches. Added with ``add_event``."""
    outputs: tuple[tuple[str, str, Callable[..., Any]], ...] = ()
    """``(effect, key, output)``: ``output(view)`` of a ``fem.ramp.StepView`` returns a number or a list of
    numbers per load step, reported as ``effect_outputs[key]``. Added with ``add_output``."""
    owners: Mapping[str, str] = field(default_factory=dict)
    """Which effect set each field (so that two effects cannot silently set the same one)."""

    def set(self, effect: str, **changes: Any) -> Physics:
        for name in changes:
            if name in self.owners and self.owners[name] != effect:
                raise ValueError(
                    f"ModelConfig.effects: {effect!r} and {self.owners[name]!r} both set the model's {name}; "
                    "switch on only one of them"
                )
        owners = {**self.owners, **{name: effect for name in changes}}
        return dataclasses.replace(self, owners=owners, **changes)

    def _added(self, field_name: str, effect: str, item: tuple, what: str, thing: Any) -> Physics:
        if not callable(thing):
            raise TypeError(f"effect {effect!r}: {what}; got {thing!r}")
        return dataclasses.replace(self, **{field_name: (*getattr(self, field_name), item)})

    def add_stiffness(self, effect: str, term: Callable[..., Any]) -> Physics:
        """With ``term`` added to the stiffness (see ``stiffness_terms``): the extension point of an effect
        whose physics is a material law or a spring the linear model can hold (several effects may add one)."""
        return self._added("stiffness_terms", effect, (effect, term), "add_stiffness takes a callable term(pm, basis, physics)", term)

    def add_mesh_change(self, effect: str, change: Callable[..., Any]) -> Physics:
        """With ``change`` applied to the meshed phantom before the body is built (see ``mesh_changes``)."""
        return self._added("mesh_changes", effect, (effect, change), "add_mesh_change takes a callable change(pm, physics)", change)

    def add_preload(self, effect: str, load: Callable[..., Any]) -> Physics:
        """With ``load`` applied before the indentation (see ``preloads``); the run reports the target's
        displacement under it as ``effect_outputs[f"{effect}_target_displacement_mm"]``."""
        if any(name == effect for name, _ in self.preloads):
            raise ValueError(f"effect {effect!r}: adds a second preload; an effect adds at most one (sum its loads)")
        return self._added("preloads", effect, (effect, load), "add_preload takes a callable load(pm, basis, physics)", load)

    def add_event(self, effect: str, event: Any) -> Physics:
        """With ``event`` (a ``fem.physics.RampEvent``) watched at every load step (see ``events``)."""
        if any(name == effect for name, _ in self.events):
            raise ValueError(f"effect {effect!r}: adds a second ramp event; an effect adds at most one")
        if not isinstance(event, RampEvent):
            raise TypeError(f"effect {effect!r}: add_event takes a fem.physics.RampEvent (subclass it); got {event!r}")
        return dataclasses.replace(self, events=(*self.events, (effect, event)))

    def add_output(self, effect: str, key: str, output: Callable[..., Any]) -> Physics:
        """With ``output(view)`` reported per load step as ``effect_outputs[key]`` (see ``outputs``)."""
        if not isinstance(key, str) or not key.isidentifier():
            raise TypeError(f"effect {effect!r}: add_output's key {key!r} is not an identifier")
        if any(k == key for _, k, _ in self.outputs):
            raise ValueError(f"effect {effect!r}: output {key!r} is already added (each key once)")
        return self._added("outputs", effect, (effect, key, output), "add_output takes a callable output(view)", output)
