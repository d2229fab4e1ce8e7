"""The planning station: a page served at ``/`` by ``targetmotion serve``, and what its API routes compute.

The page (``planner/station/``: plain HTML, CSS and JavaScript, no CDN) talks only to the documented API:
``GET /v1/space`` for its form, ``POST /v1/plan`` for the plan, ``POST /v1/section`` for the phantom's outline
through the needle axis, ``POST /v1/sensitivity`` for the bar chart, and ``POST /v1/estimate`` for an uploaded
strain image. An upload is read from the request body in memory (``elastography.images.Upload``): no copy on
disk, its file name not kept, and of a DICOM header only the pixels, spacing and frame time are read, so no
patient field reaches a response, a log or the state home.
"""

from __future__ import annotations

from typing import Any

from fem.params import GEOMETRIES, PHANTOM_BOUNDS, SUPPORTS, PhantomParams
from planner.estimate import PRIOR_FRICTION, PRIOR_FRICTION_SD
from planner.planning import DEFAULT_INDENTATION_MM, DEFAULT_TOLERANCE_MM, Planner
from surrogate.features import BONDED_AS, DEFAULT_FRICTION

MAX_UPLOAD_BYTES = 16 * 1024 * 1024
"""Largest strain image accepted by ``POST /v1/estimate`` (a 1000 x 1000 float64 image is 8 MB)."""
ASSETS = ("index.html", "station.js", "station.css")
"""The page's files, served from the installed package."""

FIELDS = (
    # name, label, unit, slider (a "what if" parameter), scale
    ("skin_modulus_mpa", "skin modulus", "MPa", True, "log"),
    ("skin_thickness_mm", "skin thickness", "mm", True, "linear"),
    ("target_depth_mm", "target depth", "mm", True, "linear"),
    ("offset_mm", "lateral target offset", "mm", True, "linear"),
    ("target_modulus_mpa", "target modulus", "MPa", False, "log"),
    ("target_diameter_mm", "target diameter", "mm", False, "linear"),
    ("gel_modulus_kpa", "gel modulus", "kPa", False, "log"),
    ("support_removed_fraction", "freed part of the support (partial)", "", False, "linear"),
)
"""What the page's form edits, in the order shown; the ranges come from ``PHANTOM_BOUNDS`` and Table I."""

SENSITIVITY_STEPS = {
    "skin_modulus_mpa": ("factor", 1.25), "skin_thickness_mm": ("plus", 0.2), "target_depth_mm": ("plus", 1.0),
    "offset_mm": ("plus", 0.5), "target_modulus_mpa": ("factor", 1.25), "target_diameter_mm": ("plus", 0.5),
}
"""How far each parameter moves either way in ``POST /v1/sensitivity`` unless the request gives its own step:
a tenth to a fifth of Table I's range (moduli as a factor), a step whose effect on the motion shows."""


def space(planner: Planner) -> dict[str, Any]:
    """The form's fields: label, unit, default, allowed range, Table I's range (what the shipped models were trained
    over; a slider spans it), scale; the friction prior the plan assumes."""
    from sampling.space import table_i

    table = {d.name: (d.low, d.high) for d in table_i().dimensions}
    defaults = PhantomParams()
    fields = []
    for name, label, unit, slider, scale in FIELDS:
        lo, hi = PHANTOM_BOUNDS[name]
        tlo, thi = table.get(name, (lo, hi))
        if name == "offset_mm":
            tlo = -thi  # the model learnt both sides (the partial support's too)
        fields.append({"name": name, "label": label, "unit": unit, "default": getattr(defaults, name), "min": lo, "max": hi,
                       "table_i": [tlo, thi] if name in table else None, "slider": slider, "scale": scale})
    return {"fields": fields, "geometries": list(GEOMETRIES), "supports": list(SUPPORTS),
            "default_target_depth_mm": {g: PhantomParams(geometry=g).target_depth_mm for g in GEOMETRIES},
            "indentation_mm": {"default": DEFAULT_INDENTATION_MM, "min": 0.5, "max": 20.0},
            "tolerance_mm": {"default": DEFAULT_TOLERANCE_MM, "min": 0.05, "max": 100.0},
            "friction": {"prior_mean": PRIOR_FRICTION, "prior_sd": PRIOR_FRICTION_SD, "paper": DEFAULT_FRICTION, "min": 0.0,
                         "max": BONDED_AS}, "model_version": planner.version}


def sensitivity(planner: Planner, params: PhantomParams, indentation_mm: float, friction: float,
                steps: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """The change of the predicted target motion when each parameter moves by its step either way, largest first.

    A step that would leave the allowed range or the phantom is taken on one side only (the change is then that
    side's); with neither side allowed the change is ``None``. A central difference reads 0 where the motion is
    symmetric in the parameter (the offset of a centred target with full support): the parameter may still
    move the target sideways."""
    base = planner.predict(params, indentation_mm, friction)["motion_mm"]
    rows = []
    for name, (kind, default) in SENSITIVITY_STEPS.items():
        step = float((steps or {}).get(name, default))
        value = getattr(params, name)
        moved = []
        for sign in (-1.0, 1.0):
            v = value * step**sign if kind == "factor" else value + sign * step
            try:
                moved.append((v, planner.predict(params.replaced(**{name: v}), indentation_mm, friction)["motion_mm"]))
            except ValueError:  # outside the allowed range or the phantom: that side is left out
                moved.append((value, base))
        (lo_v, lo_m), (hi_v, hi_m) = moved
        sides = (lo_v != value) + (hi_v != value)
        change = (hi_m - lo_m) / sides if sides else None  # neither side allowed: unknown, not zero
        label = next(f[1] for f in FIELDS if f[0] == name)
        unit = next(f[2] for f in FIELDS if f[0] == name)
        rows.append({"name": name, "label": label, "unit": unit, "step": step, "kind": kind, "low": lo_v, "high": hi_v,
                     "motion_low_mm": lo_m, "motion_high_mm": hi_m, "change_mm": change})
    return sorted(rows, key=lambda r: -abs(r["change_mm"] or 0.0))
