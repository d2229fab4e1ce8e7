"""The one interface every physical effect implements, and the resolved physics the model runs.

An effect is a small declarative class: its name, a one-line physical description, its parameters (unit,
bounds, default, and the value at which it reduces exactly to the baseline model), the measurements that
can reveal it, the effects it cannot be combined with, and ``apply``, which writes its settings into a
``Physics`` record. ``fem.model`` reads only ``Physics``; it never looks at effect names. The numerical
work an effect needs (a foundation's springs, a Prony integrator, a Newton solver) lives in the effect's
own module and is called from the model through ``Physics``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from fem.params import PhantomParams

REVEALED_BY = ("force", "time series", "large indentation", "boundary case", "misalignment")
"""The kinds of measurement an effect can declare it shows up in."""


@dataclass(frozen=True)
class Parameter:
    """One parameter of an effect. Numeric unless ``choices`` is given."""

    name: str
    unit: str
    description: str
    default: float | str
    """The value used when the parameter is not given (a representative one)."""
    baseline: float | str
    """The value at which the effect reduces exactly to the baseline model."""
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    def check(self, effect: str, value: Any) -> float | str:
        where = f"effect {effect!r}, parameter {self.name!r}"
        if self.choices:
            if value not in self.choices:
                raise ValueError(f"{where}: got {value!r}; allowed: {', '.join(map(repr, self.choices))}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: got {value!r}; expected a number in [{self.low:g}, {self.high:g}] {self.unit}") from None
        value = float(value)
        if math.isnan(value) or not (self.low <= value <= self.high):
            raise ValueError(f"{where}: got {value!r}; allowed: [{self.low:g}, {self.high:g}] {self.unit}")
        return value

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "unit": self.unit, "description": self.description}
        if self.choices:
            out["choices"] = list(self.choices)
        else:
            out["bounds"] = [_json_number(self.low), _json_number(self.high)]
        out["default"] = _json_number(self.default)
        out["baseline"] = _json_number(self.baseline)
        return out


def _json_number(x: Any) -> Any:
    """JSON has no infinity: write it as the string ``"inf"`` (which ``--effect k=inf`` also accepts)."""
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


@dataclass(frozen=True)
class Physics:
    """What the model simulates, after every effect has been applied to the baseline."""

    phantom: PhantomParams
    friction: float
    """Coulomb coefficient indentor/skin; ``0`` frictionless, ``inf`` bonded."""
    support_mode: str = "bonded"
    """How the supported part of the back face is held: ``bonded``, ``sliding`` or ``foundation``."""
    foundation_stiffness: float = math.inf
    """Elastic foundation, N/mm per mm^2 of support (``foundation`` mode)."""
    gel_poisson_ratio: float | None = None
    """Near-incompressible gel (mean-dilatation formulation); ``None``: the phantom's ratio, displacement form."""
    incompressible_scope: str = "gel"
    interface_shear_stiffness: float = math.inf
    """Tangential stiffness of the target/gel interface, N/mm per mm^2; ``inf`` bonded, ``0`` free sliding."""
    body_force: tuple[float, float, float] | None = None
    """Gravity preload, N/mm^3 (density times g, along -z)."""
    prony: tuple[tuple[float, float], ...] = ()
    """Gel relaxation: ``(g_i, tau_i s)`` pairs; the phantom's gel modulus is the relaxed one."""
    speed_mm_s: float = 2.0
    hold_s: float = 0.0
    rupture_threshold_n: float = math.inf
    rupture_strain_threshold: float = math.inf
    """The skin's largest principal element strain at which it punctures (``fem.effects.rupture``)."""
    rupture_residual_fraction: float = 1.0
    large_deformation: bool = False
    indentor_edge_radius_mm: float = 0.0
    """The indentor rim's fillet radius (``0``: the sharp flat punch)."""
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


class Effect:
    """Base class of the effects. Subclasses set the class attributes and implement ``apply``."""

    name: ClassVar[str]
    description: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    revealed_by: ClassVar[tuple[str, ...]] = ()
    incompatible: ClassVar[Mapping[str, str]] = {}
    """Other effects it cannot run with, and why."""
    nonlinear: ClassVar[bool] = False
    """Whether it makes the solve nonlinear (its cost is benchmarked against the linear run)."""

    @classmethod
    def resolve(cls, given: Mapping[str, Any]) -> dict[str, float | str]:
        """The effect's full parameter set: ``given`` checked against the bounds, the rest at defaults."""
        known = {p.name: p for p in cls.parameters}
        unknown = sorted(set(given) - set(known))
        if unknown:
            allowed = ", ".join(known) or "none (it takes no parameters)"
            raise ValueError(f"effect {cls.name!r}: unknown parameter {unknown[0]!r}; allowed: {allowed}")
        return {name: p.check(cls.name, given[name]) if name in given else p.default for name, p in known.items()}

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        """Whether ``values`` are the parameter values at which the effect reduces to the baseline."""
        return bool(cls.parameters) and all(values[p.name] == p.baseline for p in cls.parameters)

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def describe(cls) -> dict[str, Any]:
        return {
            "name": cls.name,
            "description": cls.description,
            "parameters": [p.describe() for p in cls.parameters],
            "revealed_by": list(cls.revealed_by),
            "incompatible_with": dict(cls.incompatible),
            "nonlinear": cls.nonlinear,
        }
