"""``PhantomEstimate``: phantom parameters with their uncertainties, as elastography delivers them.

Elastography measures stiffness relative to the gel (modulus ratios), and the skin thickness, target depth
and diameter from the segmented modulus map, each with a standard deviation. The planner draws samples
from the estimate and carries them through the surrogate: ratios are log-normal (they are positive and
their errors multiplicative), lengths normal, truncated to the phantom's valid range.

>>> est = PhantomEstimate(skin_modulus_ratio=50.0, skin_modulus_ratio_sd=5.0, target_depth_mm=20.0, target_depth_sd_mm=0.5)
>>> est.mean_params().skin_modulus_mpa
0.5
>>> cols = est.sample_columns(1000, seed=0)
>>> round(float(cols["target_depth_mm"].std()), 1)
0.5
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fem.params import GEOMETRIES, SUPPORTS, PhantomParams, Record, phantom_columns
from fem.validation import check_choice, check_number

SCHEMA_VERSION = 1
LENGTHS = ("skin_thickness_mm", "target_depth_mm", "target_diameter_mm", "offset_mm")
RATIOS = ("skin_modulus_ratio", "target_modulus_ratio")


@dataclass(frozen=True)
class PhantomEstimate(Record):
    """Means and standard deviations of what elastography measures; the rest as in ``PhantomParams``.

    Moduli are given as ratios to the gel (``gel_modulus_kpa``, supplied by the user, 10 kPa by default):
    ``skin_modulus_mpa = skin_modulus_ratio * gel_modulus_kpa / 1000``. A standard deviation of 0 means
    the value is known exactly.
    """

    record_schema: ClassVar[int] = SCHEMA_VERSION

    skin_modulus_ratio: float = 50.0
    skin_modulus_ratio_sd: float = 0.0
    target_modulus_ratio: float = 50.0
    target_modulus_ratio_sd: float = 0.0
    skin_thickness_mm: float = 1.5
    skin_thickness_sd_mm: float = 0.0
    target_depth_mm: float = 20.0
    target_depth_sd_mm: float = 0.0
    target_diameter_mm: float = 8.0
    target_diameter_sd_mm: float = 0.0
    offset_mm: float = 0.0
    offset_sd_mm: float = 0.0
    gel_modulus_kpa: float = 10.0
    geometry: str = "cube"
    support: str = "full"
    source: str = ""
    """Where the estimate came from (an image file, a study id), for the plan's record."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_choice(name, "geometry", self.geometry, GEOMETRIES)
        check_choice(name, "support", self.support, SUPPORTS)
        for f in RATIOS:
            check_number(name, f, getattr(self, f), low=1e-3, high=1e4)
        for f in ("skin_thickness_mm", "target_depth_mm", "target_diameter_mm"):
            check_number(name, f, getattr(self, f), low=1e-3, high=200.0)
        check_number(name, "offset_mm", self.offset_mm, low=-50.0, high=50.0)
        check_number(name, "gel_modulus_kpa", self.gel_modulus_kpa, low=1e-3, high=1e4)
        for f in (*RATIOS, *LENGTHS):
            sd = f"{f}_sd" if f in RATIOS else f.replace("_mm", "_sd_mm")
            check_number(name, sd, getattr(self, sd), low=0.0, high=1e4)
        if not isinstance(self.source, str):
            raise TypeError(f"{name}.source: got {self.source!r}; expected a string")
        self.mean_params()  # the means must make a valid phantom

    def sd_of(self, field: str) -> float:
        return getattr(self, f"{field}_sd" if field in RATIOS else field.replace("_mm", "_sd_mm"))

    @property
    def uncertain(self) -> bool:
        return any(self.sd_of(f) > 0 for f in (*RATIOS, *LENGTHS))

    def mean_params(self, **fixed: Any) -> PhantomParams:
        """The phantom at the estimate's means (``fixed`` adds or overrides other ``PhantomParams`` fields)."""
        gel_mpa = 1e-3 * self.gel_modulus_kpa
        return PhantomParams(**{
            "geometry": self.geometry, "support": self.support, "gel_modulus_kpa": self.gel_modulus_kpa,
            "skin_modulus_mpa": self.skin_modulus_ratio * gel_mpa, "target_modulus_mpa": self.target_modulus_ratio * gel_mpa,
            **{f: getattr(self, f) for f in LENGTHS}, **fixed,
        })

    def sample_columns(self, n: int, seed: int = 0, base: PhantomParams | None = None) -> dict[str, np.ndarray]:
        """``n`` draws as columns of every ``PhantomParams`` field (the others from ``base`` or the means)."""
        if n < 1:
            raise ValueError(f"samples: got {n}; at least 1")
        rng = np.random.default_rng(seed)
        cols = phantom_columns(base or self.mean_params(), n)
        gel_mpa = 1e-3 * self.gel_modulus_kpa
        for f, out in (("skin_modulus_ratio", "skin_modulus_mpa"), ("target_modulus_ratio", "target_modulus_mpa")):
            mean, sd = getattr(self, f), self.sd_of(f)
            s2 = np.log1p((sd / mean) ** 2)  # the log-normal with this mean and standard deviation
            cols[out] = gel_mpa * mean * np.exp(rng.normal(-0.5 * s2, np.sqrt(s2), n))
        for f in LENGTHS:
            cols[f] = rng.normal(getattr(self, f), self.sd_of(f), n)
        cols["skin_thickness_mm"] = np.maximum(cols["skin_thickness_mm"], 0.05)
        cols["target_diameter_mm"] = np.maximum(cols["target_diameter_mm"], 0.5)
        return cols
