"""The records that describe one FE run: the phantom (``PhantomParams``) and the model (``ModelConfig``).

Units are in the field names: mm, MPa (kPa for the soft gel), N. Defaults are the paper's baseline
(op den Buijs et al., section III and Table I): a 40 mm gel cube, a 1.5 mm skin of 0.5 MPa on the indented
face, a 10 kPa gel, an 8 mm target of 0.5 MPa at 20 mm depth, a 2 mm flat indentor, Poisson ratio 0.3,
Coulomb friction 0.1, 6 mm indentation in 20 quasi-static steps.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from fem.effects import validate_effects
from fem.physics import DEFAULT_FRICTION
from fem.validation import check_choice, check_known_fields, check_number, check_schema

SCHEMA_VERSION = 1

GEOMETRIES = ("cube", "hemisphere")
SUPPORTS = ("full", "partial")

CUBE_SIZE_MM = 40.0
"""Edge of the gel cube; the skin layer is deposited on top of it (the indented face)."""
HEMISPHERE_RADIUS_MM = 50.0
"""Radius of the gel hemisphere (100 mm diameter); the skin shell lies outside it."""
HEMISPHERE_INDENT_HEIGHT_MM = 20.0
"""Height above the flat base at which the horizontal indentor meets the hemisphere."""
DEFAULT_TARGET_DEPTH_MM = {"cube": 20.0, "hemisphere": 25.0}
"""Target depth along the indentor axis, from the outer skin surface to the target centre. The paper
gives 20 mm for the cube and says only that the hemisphere's target lay deeper; we take 25 mm, the deep end
of Table I's range, so that the default hemisphere lies inside the sampled space."""
FIT_MARGIN_MM = 0.5
"""Least clearance between the target and the skin, the phantom's faces, or the support."""
ENTRY_MARGIN_MM = 5.0
"""Least distance from the indentor's rim to the cube's side faces, or to the hemisphere's base: the
usable area of the skin for an entry point (``PhantomParams.entry_mm``)."""


PHANTOM_BOUNDS = {
    "support_removed_fraction": (0.05, 0.9),
    "skin_thickness_mm": (0.3, 5.0),
    "skin_modulus_mpa": (0.005, 50.0),
    "gel_modulus_kpa": (0.5, 1000.0),
    "target_modulus_mpa": (0.005, 50.0),
    "target_diameter_mm": (1.0, 20.0),
    "target_depth_mm": (2.0, 80.0),
    "offset_mm": (-15.0, 15.0),
    "entry_mm": (-15.0, 15.0),
    "indentor_diameter_mm": (0.5, 10.0),
    # The baseline model is linear elastic; nu -> 0.5 needs the near_incompressible effect.
    "poisson_ratio": (0.0, 0.49),
}
"""Allowed range of each numeric ``PhantomParams`` field (closed intervals); fit checks come on top."""


def _check_fields(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    name = cls.__name__
    if not isinstance(data, Mapping):
        raise TypeError(f"{name}: expected a JSON object (mapping), got {type(data).__name__}")
    check_schema(name, data, cls.record_schema)
    known = {f.name for f in dataclasses.fields(cls)}
    body = {k: v for k, v in data.items() if k != "schema_version"}
    check_known_fields(name, body, known)
    return body


class Record:
    """JSON round-trip shared by the records (``to_dict``/``from_dict``/``to_json``/``from_json``), for frozen
    dataclasses; ``record_schema`` is the schema version they write and accept."""

    record_schema: ClassVar[int] = SCHEMA_VERSION

    def to_dict(self) -> dict[str, Any]:
        out = {"schema_version": self.record_schema}
        out.update(dataclasses.asdict(self))  # type: ignore[call-overload]
        return out

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):  # noqa: ANN206 - returns cls
        return cls(**_check_fields(cls, data))

    @classmethod
    def from_json(cls, text: str):  # noqa: ANN206
        return cls.from_dict(json.loads(text))

    def replaced(self, **changes: Any):  # noqa: ANN201
        """A copy with ``changes`` applied and validated (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class PhantomParams(Record):
    """Geometry, materials and alignment of one phantom.

    Positions are in the phantom's frame, along the image plane's lateral axis from the reference line (the
    cube's face centre line, or the hemisphere's indentation height): the target lies ``offset_mm`` to the
    side of it, at ``target_depth_mm`` below the outer skin surface along the indentor axis; the indentor (the
    needle's entry point) enters the skin at ``entry_mm`` (default 0: on the reference line), so the
    needle/target misalignment is ``offset_mm - entry_mm``. ``target_depth_mm`` left as ``None`` takes the
    geometry's default (``DEFAULT_TARGET_DEPTH_MM``).
    """

    geometry: str = "cube"
    support: str = "full"
    support_removed_fraction: float = 0.5
    skin_thickness_mm: float = 1.5
    skin_modulus_mpa: float = 0.5
    gel_modulus_kpa: float = 10.0
    target_modulus_mpa: float = 0.5
    target_diameter_mm: float = 8.0
    target_depth_mm: float | None = None
    offset_mm: float = 0.0
    indentor_diameter_mm: float = 2.0
    poisson_ratio: float = 0.3
    entry_mm: float = 0.0
    """Lateral position of the indentor on the skin (the needle's entry point) from the reference line."""

    def __post_init__(self) -> None:
        n = "PhantomParams"
        check_choice(n, "geometry", self.geometry, GEOMETRIES)
        check_choice(n, "support", self.support, SUPPORTS)
        if self.target_depth_mm is None:
            object.__setattr__(self, "target_depth_mm", DEFAULT_TARGET_DEPTH_MM[self.geometry])
        for name, (lo, hi) in PHANTOM_BOUNDS.items():
            object.__setattr__(self, name, check_number(n, name, getattr(self, name), lo, hi))
        self._check_fit()

    @property
    def target_radius_mm(self) -> float:
        return 0.5 * self.target_diameter_mm

    @property
    def indentor_radius_mm(self) -> float:
        return 0.5 * self.indentor_diameter_mm

    def _check_fit(self) -> None:
        """The target must lie inside the gel, clear of the skin and the faces, before anything is meshed."""
        n, m = "PhantomParams", FIT_MARGIN_MM
        t, r, d, off = self.skin_thickness_mm, self.target_radius_mm, self.target_depth_mm, self.offset_mm
        shallowest = t + r + m
        if d < shallowest:
            raise ValueError(
                f"{n}.target_depth_mm: got {d!r}; the target (radius {r} mm) must clear the "
                f"{t} mm skin by {m} mm, so the depth must be >= {shallowest:g} mm"
            )
        if self.geometry == "cube":
            deepest = t + CUBE_SIZE_MM - r - m
            if d > deepest:
                raise ValueError(
                    f"{n}.target_depth_mm: got {d!r}; the target must clear the back face, "
                    f"so the depth must be <= {deepest:g} mm for a {r} mm radius and {t} mm skin"
                )
            widest = 0.5 * CUBE_SIZE_MM - r - m
            if abs(off) > widest:
                raise ValueError(
                    f"{n}.offset_mm: got {off!r}; a target of radius {r} mm must stay inside the "
                    f"{CUBE_SIZE_MM:g} mm cube, so |offset| must be <= {widest:g} mm"
                )
            if self.indentor_radius_mm > 0.25 * CUBE_SIZE_MM:
                raise ValueError(
                    f"{n}.indentor_diameter_mm: got {self.indentor_diameter_mm!r}; allowed up to "
                    f"{0.5 * CUBE_SIZE_MM:g} mm on the {CUBE_SIZE_MM:g} mm cube"
                )
        reach = 0.5 * CUBE_SIZE_MM - self.indentor_radius_mm - ENTRY_MARGIN_MM
        if abs(self.entry_mm) > reach:
            where = "side faces" if self.geometry == "cube" else "base (and as far towards the pole)"
            raise ValueError(
                f"{n}.entry_mm: got {self.entry_mm!r}; the indentor's rim must stay {ENTRY_MARGIN_MM:g} mm inside the "
                f"skin's usable area (from the {where}), so |entry_mm| must be <= {reach:g} mm for a "
                f"{self.indentor_diameter_mm:g} mm indentor"
            )
        if self.geometry != "cube":
            h = HEMISPHERE_INDENT_HEIGHT_MM
            outer = HEMISPHERE_RADIUS_MM + t
            surface_x = math.sqrt(outer**2 - h**2)
            cx, cz = surface_x - d, h + off
            reach = math.hypot(cx, cz) + r
            if reach > HEMISPHERE_RADIUS_MM - m or cx < -HEMISPHERE_RADIUS_MM:
                raise ValueError(
                    f"{n}.target_depth_mm: got {d!r} (offset_mm {off!r}); the target of radius {r} mm "
                    f"must lie inside the {HEMISPHERE_RADIUS_MM:g} mm gel hemisphere with {m} mm clearance"
                )
            if cz - r < m:
                raise ValueError(
                    f"{n}.offset_mm: got {off!r}; the target (radius {r} mm, centre at height {cz:g} mm) "
                    f"must clear the base, so offset_mm must be >= {r + m - h:g}"
                )
            if self.indentor_radius_mm > 0.5 * h:
                raise ValueError(
                    f"{n}.indentor_diameter_mm: got {self.indentor_diameter_mm!r}; allowed up to {h:g} mm "
                    f"on the hemisphere (indented {h:g} mm above its base)"
                )


CONTACT_LIMITS = ("frictionless", "bonded")
SOLVERS = ("pardiso", "superlu")


def phantom_columns(params: PhantomParams, n: int) -> dict[str, Any]:
    """Every ``PhantomParams`` field of ``params`` repeated ``n`` times as a numpy column (vectorised queries)."""
    import numpy as np

    return {f.name: np.full(n, getattr(params, f.name), dtype=object if isinstance(getattr(params, f.name), str) else float)
            for f in dataclasses.fields(PhantomParams)}


@dataclass(frozen=True)
class EffectSpec(Record):
    """One optional physical effect switched on in the model, with its parameters."""

    name: str
    params: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"EffectSpec.name: got {self.name!r}; expected an effect name (see `targetmotion effects`)")
        object.__setattr__(self, "params", dict(self.params))

    def __hash__(self) -> int:
        return hash((self.name, tuple(sorted(self.params.items()))))


@dataclass(frozen=True)
class ModelConfig(Record):
    """How the phantom is modelled and loaded.

    ``friction`` is the Coulomb coefficient between indentor and skin; ``0`` is frictionless and the
    string ``"bonded"`` the no-slip limit. ``mesh_refinement`` scales every mesh size by ``1/refinement``
    (1 = production). ``indentation_mm`` is reached in ``load_steps`` equal quasi-static increments.
    """

    friction: float | str = DEFAULT_FRICTION
    mesh_refinement: float = 1.0
    element_order: int = 2
    load_steps: int = 20
    indentation_mm: float = 6.0
    solver: str = "pardiso"
    effects: tuple[EffectSpec, ...] = ()

    def __post_init__(self) -> None:
        n = "ModelConfig"
        if isinstance(self.friction, str):
            if self.friction != "bonded":
                raise ValueError(f"{n}.friction: got {self.friction!r}; allowed: a number in [0, 2] or 'bonded'")
        else:
            object.__setattr__(self, "friction", check_number(n, "friction", self.friction, 0.0, 2.0))
        object.__setattr__(self, "mesh_refinement", check_number(n, "mesh_refinement", self.mesh_refinement, 0.25, 4.0))
        if isinstance(self.element_order, bool) or self.element_order not in (1, 2):
            raise ValueError(f"{n}.element_order: got {self.element_order!r}; allowed: 1 (linear) or 2 (quadratic tetrahedra)")
        object.__setattr__(self, "element_order", int(self.element_order))
        object.__setattr__(self, "load_steps", check_number(n, "load_steps", self.load_steps, 1, 1000, integer=True))
        object.__setattr__(self, "indentation_mm", check_number(n, "indentation_mm", self.indentation_mm, 0.0, 15.0, low_open=True))
        check_choice(n, "solver", self.solver, SOLVERS)
        if isinstance(self.effects, (str, bytes)) or not all(isinstance(e, (EffectSpec, Mapping)) for e in self.effects):
            raise TypeError(f"{n}.effects: got {self.effects!r}; expected a list of {{'name': ..., 'params': {{...}}}}")
        effects = tuple(e if isinstance(e, EffectSpec) else EffectSpec(**e) for e in self.effects)
        object.__setattr__(self, "effects", effects)
        if effects:
            # The library of physical effects (fem/effects/, and plug-ins) validates names, parameters
            # and conflicts with the rest of this configuration.
            validate_effects(effects, self)

    @property
    def contact_law(self) -> str:
        """``frictionless``, ``coulomb`` or ``bonded``."""
        if self.friction == "bonded":
            return "bonded"
        return "frictionless" if self.friction == 0.0 else "coulomb"

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out["effects"] = [{"name": e.name, "params": dict(e.params)} for e in self.effects]
        return out
