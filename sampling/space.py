"""The parameter space a campaign samples: named ranges over the fields of ``PhantomParams``/``ModelConfig``.

A ``Dimension`` maps the unit interval onto one field's range (uniformly, or log-uniformly for moduli that
span decades); a ``ParameterSpace`` stacks them over a baseline phantom and model, turns rows of values into
run records (``points``) and gives SALib its problem on the unit cube. ``table_i`` is the paper's Table I
(op den Buijs et al.); ``SPACES`` is the registry of named spaces.

>>> space = table_i()
>>> space.names[:2]
('skin_thickness_mm', 'skin_modulus_mpa')
>>> space.from_unit([[0.5] * space.d])[0].round(3).tolist()
[1.5, 0.5, 0.5, 8.0, 20.0, 2.5]
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fem.params import EffectSpec, ModelConfig, PhantomParams, phantom_columns
from fem.validation import check_choice, check_known_fields, check_number, check_schema

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
SCALES = ("linear", "log")

_CONTINUOUS = "float"  # integer fields (element_order, load_steps) are discrete and not sampled
PHANTOM_FIELDS = tuple(f.name for f in dataclasses.fields(PhantomParams) if _CONTINUOUS in str(f.type))
"""Numeric ``PhantomParams`` fields a dimension may vary, written by their plain name."""
CONFIG_FIELDS = tuple(f"config.{f.name}" for f in dataclasses.fields(ModelConfig) if _CONTINUOUS in str(f.type))
"""Numeric ``ModelConfig`` fields, written ``config.<field>``."""
SIGNIFICANT_DIGITS = 12
"""Values from ``from_unit`` are rounded to this many significant digits: the last bits of ``exp``/``log`` then
do not leak into the records (nor into run keys hashed from them), and a base value on the grid comes back
exact (0.5 MPa, not 0.49999999999999994)."""
_EFFECT = re.compile(r"^effect\.([A-Za-z_]\w*)\.([A-Za-z_]\w*)$")
"""Effect parameters, ``effect.<name>.<param>``; the effect library validates the names when a run is built."""


def _round_significant(x: np.ndarray) -> np.ndarray:
    flat = [float(f"{v:.{SIGNIFICANT_DIGITS}g}") for v in x.ravel().tolist()]
    return np.asarray(flat, dtype=float).reshape(x.shape)


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or not (name in PHANTOM_FIELDS or name in CONFIG_FIELDS or _EFFECT.match(name)):
        raise ValueError(
            f"Dimension.name: got {name!r}; allowed: a numeric PhantomParams field ({', '.join(PHANTOM_FIELDS)}), "
            f"a ModelConfig field ({', '.join(CONFIG_FIELDS)}) or 'effect.<name>.<param>'"
        )
    return name


@dataclass(frozen=True)
class Dimension:
    """One sampled field: ``[low, high]`` reached from the unit interval, uniformly or log-uniformly.

    Parameters
    ----------
    name
        A numeric ``PhantomParams`` field (``"skin_modulus_mpa"``), a ``ModelConfig`` field
        (``"config.friction"``) or an effect parameter (``"effect.<name>.<param>"``).
    low, high
        The range, ``low < high``; ``scale="log"`` needs ``low > 0``.
    scale
        ``"linear"`` (uniform) or ``"log"`` (log-uniform: equal probability per decade).
    note
        Where the range comes from, for reports.
    """

    name: str
    low: float
    high: float
    scale: str = "linear"
    note: str = ""

    def __post_init__(self) -> None:
        _check_name(self.name)
        record = f"Dimension({self.name})"
        object.__setattr__(self, "low", check_number(record, "low", self.low))
        object.__setattr__(self, "high", check_number(record, "high", self.high))
        check_choice(record, "scale", self.scale, SCALES)
        if not self.low < self.high:
            raise ValueError(
                f"Dimension {self.name!r}: low={self.low!r} must be < high={self.high!r} (inverted or empty range)"
            )
        if self.scale == "log" and self.low <= 0:
            raise ValueError(f"Dimension {self.name!r}: low={self.low!r}; a log scale needs 0 < low < high")
        if not isinstance(self.note, str):
            raise TypeError(f"{record}.note: got {self.note!r}; expected a string")

    def from_unit(self, u: Any) -> np.ndarray:
        """Values for unit coordinates ``u`` in [0, 1] (log-uniform on a log scale), to ``SIGNIFICANT_DIGITS``."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)) or np.any((u < 0.0) | (u > 1.0)):
            bad = u[~(np.isfinite(u) & (u >= 0.0) & (u <= 1.0))]
            raise ValueError(f"Dimension {self.name!r}.from_unit: got {bad.ravel()[:3]!r}...; allowed: [0, 1]")
        if self.scale == "log":
            lo, hi = math.log(self.low), math.log(self.high)
            x = np.exp(lo + u * (hi - lo))
        else:
            x = self.low + u * (self.high - self.low)
        x = np.clip(_round_significant(x), self.low, self.high)
        return np.where(u == 1.0, self.high, np.where(u == 0.0, self.low, x))

    def to_unit(self, x: Any) -> np.ndarray:
        """Unit coordinates of values ``x`` in ``[low, high]`` (the inverse of ``from_unit``)."""
        x = np.asarray(x, dtype=float)
        span = 1e-12 * (self.high - self.low)
        inside = np.isfinite(x) & (x >= self.low - span) & (x <= self.high + span)
        if not np.all(inside):
            raise ValueError(
                f"Dimension {self.name!r}.to_unit: got {x[~inside].ravel()[:3]!r}; "
                f"allowed: [{self.low:g}, {self.high:g}]"
            )
        if self.scale == "log":
            u = (np.log(x) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        else:
            u = (x - self.low) / (self.high - self.low)
        return np.clip(u, 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _with_effect_param(effects: tuple[EffectSpec, ...], name: str, param: str, value: float) -> tuple[EffectSpec, ...]:
    for i, e in enumerate(effects):
        if e.name == name:
            return effects[:i] + (EffectSpec(name, {**e.params, param: value}),) + effects[i + 1 :]
    return effects + (EffectSpec(name, {param: value}),)


@dataclass(frozen=True)
class ParameterSpace:
    """Dimensions over a baseline phantom and model: every field not in a dimension keeps its base value.

    ``from_unit``/``to_unit`` work on ``(n, d)`` arrays with columns in ``names`` order; ``points`` turns rows of
    values into ``(PhantomParams, ModelConfig)`` pairs. Sampling itself happens on the unit cube
    (``salib_problem``), so that log dimensions are sampled log-uniformly by every design.
    """

    dimensions: tuple[Dimension, ...]
    base: PhantomParams = PhantomParams()
    config: ModelConfig = ModelConfig()

    def __post_init__(self) -> None:
        dims = tuple(self.dimensions) if not isinstance(self.dimensions, Dimension) else (self.dimensions,)
        if not dims:
            raise ValueError("ParameterSpace.dimensions: got none; at least one Dimension is needed")
        if not all(isinstance(dim, Dimension) for dim in dims):
            raise TypeError(f"ParameterSpace.dimensions: got {dims!r}; expected Dimension records")
        names = [dim.name for dim in dims]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"ParameterSpace.dimensions: repeated name(s) {', '.join(repeated)}; each field once")
        if not isinstance(self.base, PhantomParams):
            raise TypeError(f"ParameterSpace.base: got {type(self.base).__name__}; expected PhantomParams")
        if not isinstance(self.config, ModelConfig):
            raise TypeError(f"ParameterSpace.config: got {type(self.config).__name__}; expected ModelConfig")
        object.__setattr__(self, "dimensions", dims)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(dim.name for dim in self.dimensions)

    @property
    def d(self) -> int:
        return len(self.dimensions)

    def _check_shape(self, a: Any, what: str) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.d:
            raise ValueError(
                f"ParameterSpace.{what}: got an array of shape {a.shape}; expected (n, d) = (n, {self.d}) "
                f"with columns {', '.join(self.names)}"
            )
        return a

    def from_unit(self, unit: Any) -> np.ndarray:
        """Values ``(n, d)`` for unit-cube rows ``(n, d)``."""
        unit = self._check_shape(unit, "from_unit")
        return np.column_stack([dim.from_unit(unit[:, j]) for j, dim in enumerate(self.dimensions)])

    def to_unit(self, values: Any) -> np.ndarray:
        """Unit-cube rows ``(n, d)`` for values ``(n, d)``."""
        values = self._check_shape(values, "to_unit")
        return np.column_stack([dim.to_unit(values[:, j]) for j, dim in enumerate(self.dimensions)])

    def base_value(self, name: str) -> float | None:
        """The base phantom's or model's value of dimension ``name`` (``None`` for an effect not switched on)."""
        if name.startswith("config."):
            return getattr(self.config, name.removeprefix("config."))
        match = _EFFECT.match(name)
        if match:
            effect, param = match.groups()
            return next((e.params.get(param) for e in self.config.effects if e.name == effect), None)
        return getattr(self.base, name)

    def point(self, row: Any) -> tuple[PhantomParams, ModelConfig]:
        """The records for one row of values (``d`` numbers in ``names`` order)."""
        phantom: dict[str, float] = {}
        config: dict[str, Any] = {}
        effects = self.config.effects
        for name, value in zip(self.names, (float(v) for v in row), strict=True):
            match = _EFFECT.match(name)
            if match:
                effects = _with_effect_param(effects, *match.groups(), value)
            elif name.startswith("config."):
                config[name.removeprefix("config.")] = value
            else:
                phantom[name] = value
        if effects != self.config.effects:
            config["effects"] = effects
        return dataclasses.replace(self.base, **phantom), dataclasses.replace(self.config, **config)

    def points(self, values: Any) -> list[tuple[PhantomParams, ModelConfig]]:
        """One ``(PhantomParams, ModelConfig)`` pair per row of ``values`` ``(n, d)``.

        Raises
        ------
        ValueError
            For a wrong shape, or a row that makes an invalid record (the message starts with its index).
        """
        values = self._check_shape(values, "points")
        out = []
        for i, row in enumerate(values):
            try:
                out.append(self.point(row))
            except (ValueError, TypeError) as exc:
                raise ValueError(f"row {i} ({dict(zip(self.names, row.tolist()))}): {exc}") from exc
        return out

    def phantom_columns(self, values: Any) -> dict[str, np.ndarray]:
        """Columns of every ``PhantomParams`` field for rows of ``values`` (base values where no dimension
        varies them), for vectorised queries (a surrogate) without building one record per row.

        Raises
        ------
        ValueError
            If a dimension varies a ``ModelConfig`` field or an effect parameter: those are not phantom
            columns, and a query that ignored them would silently answer for the base model.
        """
        values = self._check_shape(values, "phantom_columns")
        other = [n for n in self.names if n not in PHANTOM_FIELDS]
        if other:
            raise ValueError(f"ParameterSpace.phantom_columns: dimension(s) {', '.join(other)} are not PhantomParams "
                             "fields; only a space over the phantom's fields maps onto phantom columns")
        cols = phantom_columns(self.base, values.shape[0])
        for j, name in enumerate(self.names):
            cols[name] = values[:, j].astype(float)
        return cols

    def salib_problem(self) -> dict[str, Any]:
        """SALib's problem on the unit cube; map its samples with ``from_unit``."""
        return {"num_vars": self.d, "names": list(self.names), "bounds": [[0.0, 1.0]] * self.d}

    def with_dimension(self, dim: Dimension) -> ParameterSpace:
        """A copy with ``dim`` added, or replacing the dimension of the same name in place."""
        if not isinstance(dim, Dimension):
            raise TypeError(f"ParameterSpace.with_dimension: got {type(dim).__name__}; expected a Dimension")
        if dim.name in self.names:
            dims = tuple(dim if d.name == dim.name else d for d in self.dimensions)
        else:
            dims = self.dimensions + (dim,)
        return dataclasses.replace(self, dimensions=dims)

    def with_config(self, config: ModelConfig) -> ParameterSpace:
        """A copy over another model configuration."""
        return dataclasses.replace(self, config=config)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "dimensions": [dim.to_dict() for dim in self.dimensions],
            "base": self.base.to_dict(),
            "config": self.config.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ParameterSpace:
        if not isinstance(data, Mapping):
            raise TypeError(f"ParameterSpace: expected a JSON object (mapping), got {type(data).__name__}")
        check_schema("ParameterSpace", data, SCHEMA_VERSION)
        check_known_fields("ParameterSpace", data, {"schema_version", "dimensions", "base", "config"})
        dims = []
        for entry in data.get("dimensions", ()):
            check_known_fields("Dimension", entry, {f.name for f in dataclasses.fields(Dimension)})
            dims.append(Dimension(**entry))
        return cls(
            tuple(dims),
            PhantomParams.from_dict(data.get("base", {})),
            ModelConfig.from_dict(data.get("config", {})),
        )

    def describe(self) -> str:
        """A plain-text table of the dimensions, their ranges, scales, base values and notes."""
        rows = [("dimension", "range", "scale", "base", "note")]
        for dim in self.dimensions:
            base = self.base_value(dim.name)
            base_text = "-" if base is None else f"{base:g}" if isinstance(base, float) else str(base)
            rows.append((dim.name, f"{dim.low:g} .. {dim.high:g}", dim.scale, base_text, dim.note))
        widths = [max(len(r[k]) for r in rows) for k in range(4)]
        b = self.base
        lines = [f"ParameterSpace: {self.d} dimensions; base geometry={b.geometry}, support={b.support}"]
        lines += ["  " + "  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + f"  {r[4]}".rstrip() for r in rows]
        return "\n".join(lines)


TARGET_DIAMETER_NOTE = (
    'Table I prints "(0.6 mm, 1.0 mm)", a typo: read as 6.0-10.0 mm since the 8.0 mm baseline lies between'
)
TABLE_I_DEPTH_MM = 20.0
"""Base target depth of the Table I space, for both geometries: the middle of the 15-25 mm range."""


def table_i(geometry: str = "cube", support: str = "full") -> ParameterSpace:
    """The paper's Table I sensitivity ranges around its baseline phantom.

    Moduli span two decades and are sampled log-uniformly. The lateral offset covers Table I's alignments
    (centred, 2.5 mm, 5.0 mm) as a continuous range. The base target depth is 20 mm for either geometry,
    inside the 15-25 mm range (the hemisphere's own default, 25 mm, is the range's edge).
    """
    dims = (
        Dimension("skin_thickness_mm", 1.0, 2.0, note="Table I: 1.0-2.0 mm, baseline 1.5 mm"),
        Dimension("skin_modulus_mpa", 0.05, 5.0, "log", note="Table I: 0.05-5.0 MPa, baseline 0.5 MPa"),
        Dimension("target_modulus_mpa", 0.05, 5.0, "log", note="Table I: 0.05-5.0 MPa, baseline 0.5 MPa"),
        Dimension("target_diameter_mm", 6.0, 10.0, note=TARGET_DIAMETER_NOTE),
        Dimension("target_depth_mm", 15.0, 25.0, note="Table I: 15-25 mm, baseline 20 mm"),
        Dimension("offset_mm", 0.0, 5.0, note="Table I alignment: centred, 2.5 and 5.0 mm lateral offset"),
    )
    base = PhantomParams(geometry=geometry, support=support, target_depth_mm=TABLE_I_DEPTH_MM)
    return ParameterSpace(dims, base=base)


SPACES: dict[str, Callable[..., ParameterSpace]] = {"table1": table_i}
"""Named parameter spaces: name -> factory taking ``geometry`` and ``support``."""
