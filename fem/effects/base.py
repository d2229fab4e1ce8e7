"""The one interface every physical effect implements, and the resolved physics the model runs.

An effect is a small declarative class: its name, a one-line physical description, its parameters (unit,
bounds, default, and the value at which it reduces exactly to the baseline model), the measurements that
can reveal it, what it conflicts with (``conflicts``), its cost class, the grid ``diagnose`` fits it over,
and ``apply``, which writes its settings into a ``Physics`` record. Effects outside the package register
under the entry-point group ``targetmotion.effects`` (``fem.effects.registry``). The core reads only ``Physics``
(``fem.physics``), never an effect's name; the numerics an effect needs (a foundation's springs, a Prony
integrator, a Newton solver) live in the core modules that use them, and an effect acts on the model through
``Physics``' settings and its extension points (``add_stiffness``, ``add_mesh_change``, ``add_preload``,
``add_event``, ``add_output``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from fem.physics import Physics

REVEALED_BY = ("force", "time series", "large indentation", "boundary case", "misalignment")
"""The kinds of measurement an effect can declare it shows up in."""
COSTS = ("linear", "stepped", "nonlinear")
"""An effect's cost class: one linear solve per load step (the baseline's cost), extra time steps of linear
solves (relaxation), or Newton iterations per step; ``diagnose`` runs the costlier grids first."""


@dataclass(frozen=True, kw_only=True)
class Parameter:
    """One parameter of an effect. Numeric unless ``choices`` is given. Keyword-only: a default, a baseline
    and two bounds side by side are otherwise indistinguishable."""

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

    def __post_init__(self) -> None:
        where = f"Parameter {self.name!r}"
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise TypeError(f"Parameter.name: got {self.name!r}; expected an identifier (it is a key in --effect NAME:key=value)")
        object.__setattr__(self, "choices", tuple(self.choices))
        if self.choices:
            for which in ("default", "baseline"):
                if getattr(self, which) not in self.choices:
                    raise TypeError(f"{where}: {which} {getattr(self, which)!r} is not one of its choices {self.choices}")
            return
        if self.low is None or self.high is None or not self.low <= self.high:
            raise TypeError(f"{where}: a numeric parameter needs bounds low <= high; got low={self.low!r}, high={self.high!r}")
        for which in ("default", "baseline"):
            value = getattr(self, which)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"{where}: {which} {value!r} is not a number")
        if not self.low <= self.default <= self.high:
            raise TypeError(f"{where}: default {self.default!r} outside its bounds [{self.low:g}, {self.high:g}]")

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


@dataclass(frozen=True, kw_only=True)
class DiagnosisGrid:
    """How ``diagnose`` fits an effect: the values of one parameter it runs (the others at ``fixed``) and
    interpolates between; ``parameter=None`` for an effect without parameters (one run, on or off)."""

    parameter: str | None
    values: tuple[Any, ...]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    threshold: bool = False
    """The parameter is a force threshold: a point's prediction jumps where it crosses the point's force."""
    held_at: tuple[Any, ...] = ()
    """For a threshold: the values at which the punctured phantom's sensitivities to the uncertain parameters
    are run (a punctured point takes those of the value nearest the fitted one that punctures it too)."""
    axis: str | None = None
    """How the fit interpolates between the values: ``linear``, ``log``, ``ratio`` (``v / (1 + v)``, for a
    grid reaching infinity); ``None``: in the log where the positive values span a decade, else linear."""
    choices: Mapping[Any, Mapping[str, Any]] = field(default_factory=dict)
    """Values of the grid that stand for a discrete choice of the effect's other parameters instead (the
    contact law's ``inf``: ``{"law": "bonded"}``): the run at such a value takes those parameters."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", tuple(self.values))
        object.__setattr__(self, "held_at", tuple(self.held_at))
        object.__setattr__(self, "fixed", dict(self.fixed))
        object.__setattr__(self, "choices", {k: dict(v) for k, v in dict(self.choices).items()})
        if not self.values:
            raise TypeError("DiagnosisGrid.values: empty; give the parameter values diagnose should run")
        if self.axis not in (None, "linear", "log", "ratio"):
            raise TypeError(f"DiagnosisGrid.axis: got {self.axis!r}; allowed: linear, log, ratio or None")
        stray = [k for k in self.choices if k not in self.values]
        if stray:
            raise TypeError(f"DiagnosisGrid.choices: {stray[0]!r} is not one of the values")
        if self.axis != "ratio" and any(isinstance(v, float) and math.isinf(v) for v in self.values):
            raise TypeError(f"DiagnosisGrid.values: inf needs axis 'ratio' (got {self.axis!r}): only there is it a point of the axis")


class Effect:
    """Base class of the effects. Subclasses set the class attributes and implement ``apply``."""

    name: ClassVar[str]
    description: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    revealed_by: ClassVar[tuple[str, ...]] = ()
    incompatible: ClassVar[Mapping[str, str]] = {}
    """Other effects it cannot run with, and why (``conflicts`` reads it; override that for other rules)."""
    cost: ClassVar[str] = "linear"
    """One of ``COSTS``."""
    diagnosis: ClassVar[DiagnosisGrid | None] = None
    """The grid ``diagnose`` fits it over; ``None``: not a diagnosis candidate."""
    version: ClassVar[str | None] = None
    """A plug-in's version (its distribution's, set at discovery); built-ins have none: their runs are keyed by
    the model version alone."""
    source: ClassVar[str] = "built-in"
    """Where it comes from: ``built-in`` or the plug-in's distribution name."""

    @classmethod
    def declaration_problems(cls) -> list[str]:
        """What is wrong with the class's declarations (empty if nothing): checked for every plug-in when it
        is discovered, so that a mistake names the effect instead of failing inside a run."""
        out = []
        for attr in ("name", "description"):
            if not isinstance(getattr(cls, attr, None), str) or not getattr(cls, attr):
                out.append(f"{attr} must be a non-empty string")
        if not isinstance(cls.parameters, tuple) or not all(isinstance(p, Parameter) for p in cls.parameters):
            out.append("parameters must be a tuple of fem.effects.Parameter")
        names = [p.name for p in cls.parameters if isinstance(p, Parameter)] if isinstance(cls.parameters, tuple) else []
        if len(set(names)) < len(names):
            out.append(f"parameters repeat a name: {', '.join(sorted({n for n in names if names.count(n) > 1}))}")
        unknown = [r for r in cls.revealed_by if r not in REVEALED_BY]
        if unknown:
            out.append(f"revealed_by {unknown[0]!r}; allowed: {', '.join(REVEALED_BY)}")
        if cls.cost not in COSTS:
            out.append(f"cost {cls.cost!r}; allowed: {', '.join(COSTS)}")
        g = cls.diagnosis
        if g is not None:
            if not isinstance(g, DiagnosisGrid):
                out.append("diagnosis must be a fem.effects.DiagnosisGrid or None")
            elif g.parameter is not None and g.parameter not in names:
                out.append(f"diagnosis.parameter {g.parameter!r} is not one of its parameters ({', '.join(names) or 'none'})")
            elif g.parameter is None and names and not g.fixed:
                out.append("diagnosis.parameter is None but the effect has parameters: name the one diagnose fits")
            elif any(k not in names for k in g.fixed):
                out.append(f"diagnosis.fixed names {sorted(k for k in g.fixed if k not in names)[0]!r}, not one of its parameters")
            elif any(k not in names for c in g.choices.values() for k in c):
                out.append("diagnosis.choices names a parameter that is not one of its parameters")
        if getattr(cls.apply, "__func__", None) is Effect.apply.__func__:
            out.append("apply is not implemented")
        return out

    @classmethod
    def conflicts(cls, config: Any, names: tuple[str, ...]) -> list[str]:
        """Why it cannot run in ``config`` (a ``ModelConfig``) with the effects ``names``; empty if it can."""
        return [f"{cls.name!r} cannot be combined with {other!r}: {why}" for other, why in cls.incompatible.items() if other in names]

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
            "cost": cls.cost,
            "diagnosis": None if cls.diagnosis is None else {
                "parameter": cls.diagnosis.parameter, "values": [_json_number(v) for v in cls.diagnosis.values],
                "fixed": dict(cls.diagnosis.fixed), "axis": cls.diagnosis.axis,
                "choices": {str(_json_number(k)): dict(v) for k, v in cls.diagnosis.choices.items()}},
            "source": cls.source,
            "version": cls.version,
        }
