"""Designs of experiments over a ``ParameterSpace``: points on the unit cube, with their seed and options.

Scrambled Sobol' and maximin Latin hypercubes make training sets (independent uniform points are the plain
random baseline active learning is measured against); Saltelli's scheme (SALib
``sample.sobol``) feeds the Sobol analysis (``sampling.sobol``); one-at-a-time sweeps around the baseline
reproduce the paper's Fig. 9. ``DESIGNS`` is the registry and ``make_design`` its entry point.

>>> from sampling.space import table_i
>>> design = make_design("lhs", table_i(), 8, seed=1)
>>> design.unit.shape, design.values.shape
((8, 6), (8, 6))
>>> make_design("saltelli", table_i(), 4, seed=1).n  # N (d + 2)
32
"""

from __future__ import annotations

import logging
import numbers
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.distance import pdist
from scipy.stats import qmc

from fem.params import ModelConfig, PhantomParams
from fem.validation import check_known_fields, check_schema
from sampling.space import ParameterSpace

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1


@dataclass(frozen=True, eq=False)
class Design:
    """Rows of a design on the unit cube of ``space``; ``values`` maps them onto the dimensions' ranges.

    ``unit`` is stored read-only. ``options`` holds what the design's function was given and what a report
    needs (for ``oat``, the dimension each row varies); it must be JSON-serialisable.
    """

    name: str
    space: ParameterSpace
    unit: np.ndarray
    seed: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Design.name: got {self.name!r}; expected a design name ({', '.join(DESIGNS)})")
        if not isinstance(self.space, ParameterSpace):
            raise TypeError(f"Design.space: got {type(self.space).__name__}; expected ParameterSpace")
        unit = np.array(self.unit, dtype=float)
        if unit.ndim != 2 or unit.shape[1] != self.space.d or unit.shape[0] == 0:
            raise ValueError(
                f"Design.unit: got an array of shape {unit.shape}; expected (n, d) = (n >= 1, {self.space.d}) "
                f"with columns {', '.join(self.space.names)}"
            )
        outside = ~(np.isfinite(unit) & (unit >= 0.0) & (unit <= 1.0))
        if outside.any():
            raise ValueError(f"Design.unit: {int(outside.sum())} entries outside the unit cube [0, 1]")
        unit.setflags(write=False)
        object.__setattr__(self, "unit", unit)
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral)):
            raise TypeError(f"Design.seed: got {self.seed!r}; expected an integer or None")
        object.__setattr__(self, "seed", None if self.seed is None else int(self.seed))
        object.__setattr__(self, "options", dict(self.options))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Design):
            return NotImplemented
        fields = ("name", "space", "seed", "options")
        same = all(getattr(self, f) == getattr(other, f) for f in fields)
        return same and np.array_equal(self.unit, other.unit)

    __hash__ = None  # type: ignore[assignment]

    @property
    def n(self) -> int:
        """Number of design points (rows)."""
        return self.unit.shape[0]

    @property
    def values(self) -> np.ndarray:
        """The rows mapped onto the dimensions' ranges, ``(n, d)``."""
        return self.space.from_unit(self.unit)

    def points(self) -> list[tuple[PhantomParams, ModelConfig]]:
        """One ``(PhantomParams, ModelConfig)`` pair per row."""
        return self.space.points(self.values)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "seed": self.seed,
            "options": dict(self.options),
            "space": self.space.to_dict(),
            "unit": self.unit.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Design:
        if not isinstance(data, Mapping):
            raise TypeError(f"Design: expected a JSON object (mapping), got {type(data).__name__}")
        check_schema("Design", data, SCHEMA_VERSION)
        check_known_fields("Design", data, {"schema_version", "name", "seed", "options", "space", "unit"})
        return cls(
            name=data["name"],
            space=ParameterSpace.from_dict(data["space"]),
            unit=np.asarray(data["unit"], dtype=float),
            seed=data.get("seed"),
            options=data.get("options", {}),
        )


def _check_n(n: Any, what: str = "n") -> int:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ValueError(f"{what}: got {n!r}; expected a positive integer")
    return int(n)


def _is_power_of_2(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def sobol_design(space: ParameterSpace, n: int, seed: int | None = None) -> Design:
    """Scrambled Sobol' points (Owen scrambling, scipy ``qmc.Sobol``).

    ``n`` a power of 2 keeps the sequence's balance properties; any other ``n`` is allowed with a warning.
    """
    n = _check_n(n)
    engine = qmc.Sobol(space.d, scramble=True, rng=seed)
    if _is_power_of_2(n):
        unit = engine.random_base2(n.bit_length() - 1)
    else:
        logger.warning("sobol_design: n=%d is not a power of 2; the Sobol' points lose their balance properties", n)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties.*")
            unit = engine.random(n)
    return Design("sobol", space, unit, seed, {"scramble": True})


def lhs_design(space: ParameterSpace, n: int, seed: int | None = None, candidates: int = 64) -> Design:
    """Maximin Latin hypercube: the best of ``candidates`` LHS samples by their least pairwise distance.

    The candidates are drawn one after another from ``np.random.default_rng(seed)``, so the first is the plain
    ``qmc.LatinHypercube(d, rng=seed)`` sample and the result is never worse than it.
    """
    n = _check_n(n)
    candidates = _check_n(candidates, "lhs_design candidates")
    rng = np.random.default_rng(seed)
    best, best_distance = None, -np.inf
    for _ in range(candidates):
        unit = qmc.LatinHypercube(space.d, rng=rng).random(n)
        distance = pdist(unit).min() if n > 1 else 0.0
        if distance > best_distance:
            best, best_distance = unit, distance
    logger.debug("lhs_design: n=%d, best least distance %.4g of %d candidates", n, best_distance, candidates)
    return Design("lhs", space, best, seed, {"candidates": candidates, "min_distance": float(best_distance)})


def random_design(space: ParameterSpace, n: int, seed: int | None = None) -> Design:
    """``n`` independent uniform points of the unit cube (``np.random.default_rng(seed)``): plain random
    sampling, with neither the stratification of a Latin hypercube nor the balance of Sobol' points."""
    n = _check_n(n)
    return Design("random", space, np.random.default_rng(seed).random((n, space.d)), seed, {})


def saltelli_design(space: ParameterSpace, n: int, seed: int | None = None, second_order: bool = False) -> Design:
    """Saltelli's cross-sampled Sobol' design for Sobol indices (SALib ``sample.sobol``).

    ``n`` (SALib's ``N``, a power of 2) base samples give ``n (d + 2)`` rows, or ``n (2 d + 2)`` with
    ``second_order``. Saltelli et al. (2010), doi:10.1016/j.cpc.2009.09.018.
    """
    from SALib.sample import sobol as salib_sobol

    n = _check_n(n)
    if not _is_power_of_2(n):
        below = 1 << (n.bit_length() - 1)
        raise ValueError(f"saltelli_design n: got {n}; expected a power of 2 (e.g. {below} or {2 * below})")
    unit = salib_sobol.sample(space.salib_problem(), n, calc_second_order=bool(second_order), seed=seed)
    return Design("saltelli", space, unit, seed, {"N": n, "second_order": bool(second_order)})


def oat_design(space: ParameterSpace, n_per_dim: int = 5) -> Design:
    """One-at-a-time sweeps around the base (the paper's Fig. 9).

    Row 0 is the base; then, for each dimension, ``n_per_dim`` values evenly spaced over its unit range
    (log-spaced on a log scale) with every other dimension at its base value. A sweep value that equals
    the base value is left out, so the base appears once; a curve is its dimension's rows plus row 0.
    ``options["varies"]`` names the dimension each row varies (``None`` for the base row).
    """
    n_per_dim = _check_n(n_per_dim, "oat_design n_per_dim")
    if n_per_dim < 2:
        raise ValueError(f"oat_design n_per_dim: got {n_per_dim}; expected >= 2 (the two ends of each range)")
    centre = np.empty(space.d)
    for j, dim in enumerate(space.dimensions):
        value = space.base_value(dim.name)
        if not isinstance(value, (int, float)) or not dim.low <= value <= dim.high:
            raise ValueError(
                f"oat_design: the base value of {dim.name!r} is {value!r}, outside its range "
                f"[{dim.low:g}, {dim.high:g}]; a one-at-a-time sweep runs around the base"
            )
        centre[j] = dim.to_unit(value)
    rows, varies = [centre], [None]
    for j, dim in enumerate(space.dimensions):
        for u in np.linspace(0.0, 1.0, n_per_dim):
            if np.isclose(u, centre[j], rtol=0.0, atol=1e-9):
                continue
            row = centre.copy()
            row[j] = u
            rows.append(row)
            varies.append(dim.name)
    return Design("oat", space, np.array(rows), None, {"n_per_dim": n_per_dim, "varies": varies})


DESIGNS: dict[str, Callable[..., Design]] = {
    "sobol": sobol_design,
    "lhs": lhs_design,
    "random": random_design,
    "saltelli": saltelli_design,
    "oat": oat_design,
}
"""Named designs: name -> function of ``(space, n, seed, **options)`` (``oat``: ``(space, n_per_dim)``)."""


def make_design(name: str, space: ParameterSpace, n: int, seed: int | None = None, **options: Any) -> Design:
    """Build design ``name`` with ``n`` points (Saltelli: base samples; OAT: values per dimension).

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones) or ``n`` not a positive integer.
    """
    if name not in DESIGNS:
        raise ValueError(f"design: got {name!r}; known designs: {', '.join(DESIGNS)}")
    n = _check_n(n)
    if name == "oat":
        if seed is not None:
            logger.debug("make_design: the oat design is deterministic; seed %r ignored", seed)
        return oat_design(space, n_per_dim=n, **options)
    return DESIGNS[name](space, n, seed, **options)
