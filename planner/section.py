"""The phantom's section through the needle axis, in the image frame, for drawing (the planning station).

Coordinates are ``(lateral, depth)`` in mm: ``lateral`` along the plan's ``lateral_axis`` and ``depth`` along
the needle direction, both from the reference origin (where the reference line meets the outer skin). A point
``p`` of the phantom's frame maps to ``((p - o) . lateral, (p - o) . axis)``; ``frame`` carries ``o`` and the two
axes so that a client maps a plan's entry points the same way. Outlines are closed polygons (the last point
repeats the first); the supported face is given as segments, since partial support frees part of it.

>>> s = section(PhantomParams())
>>> s["target"]["centre_mm"], s["target"]["radius_mm"]
([0.0, 20.0], 4.0)
>>> s["gel"][0], s["phantom"][2]
([-20.0, 1.5], [20.0, 41.5])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fem.geometry import phantom_geometry
from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM, PhantomParams

ARC_POINTS = 241
"""Points on the hemisphere's half circles: a chord of 0.7 mm at most, finer than a screen pixel at the
station's whole-phantom zoom."""


def _round(points: np.ndarray) -> list[list[float]]:
    return [[round(float(a), 4), round(float(b), 4)] for a, b in points]


def to_image(points: Any, origin: np.ndarray, lateral: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Phantom-frame points ``(n, 3)`` as ``(lateral, depth)`` pairs."""
    rel = np.atleast_2d(np.asarray(points, dtype=float)) - origin
    return np.column_stack([rel @ lateral, rel @ axis])


def section(params: PhantomParams) -> dict[str, Any]:
    """Outlines of the phantom, its gel, the target at rest and the supported face, in the image frame."""
    g = phantom_geometry(params)
    o, lat, ax = g.reference_origin, g.lateral, g.axis
    t = params.skin_thickness_mm

    def image(xz: np.ndarray) -> np.ndarray:  # points of the plane y = 0, given as (x, z)
        return to_image(np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]]), o, lat, ax)

    if params.geometry == "cube":
        half, size = 0.5 * CUBE_SIZE_MM, CUBE_SIZE_MM

        def box(top: float) -> np.ndarray:
            return np.array([[-half, top], [-half, 0.0], [half, 0.0], [half, top], [-half, top]])

        phantom, gel = image(box(size + t)), image(box(size))
        edge = half if g.support_cut_mm is None else g.support_cut_mm  # the back face is held where x <= edge
        supported = [image(np.array([[-half, 0.0], [edge, 0.0]]))]
    else:
        phi = np.linspace(0.0, math.pi, ARC_POINTS)

        def dome(radius: float) -> np.ndarray:
            arc = np.column_stack([radius * np.cos(phi), radius * np.sin(phi)])
            return np.vstack([arc, arc[:1]])  # closed along the flat base

        phantom, gel = image(dome(HEMISPHERE_RADIUS_MM + t)), image(dome(HEMISPHERE_RADIUS_MM))
        outer = HEMISPHERE_RADIUS_MM + t
        start = -outer if g.support_cut_mm is None else g.support_cut_mm  # partial support frees x < cut
        supported = [image(np.array([[start, 0.0], [outer, 0.0]]))]
    centre = to_image(g.target_center, o, lat, ax)[0]
    everything = np.vstack([phantom, gel])
    return {
        "geometry": params.geometry,
        "support": params.support,
        "frame": {"reference_origin_mm": [float(v) for v in o], "lateral_axis": [float(v) for v in lat],
                  "needle_direction": [float(v) for v in ax]},
        "phantom": _round(phantom),
        "gel": _round(gel),
        "supported": [_round(s) for s in supported],
        "target": {"centre_mm": [round(float(centre[0]), 4), round(float(centre[1]), 4)],
                   "radius_mm": float(g.target_radius_mm)},
        "skin_thickness_mm": float(t),
        "extent_mm": {"lateral": [float(everything[:, 0].min()), float(everything[:, 0].max())],
                      "depth": [float(everything[:, 1].min()), float(everything[:, 1].max())]},
    }
