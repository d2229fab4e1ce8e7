"""A rounded indentor rim: the flat face's edge is a fillet of radius ``rho`` instead of a sharp corner.

The paper's indentor is a flat-ended cylinder of radius ``R``; a machined one has an edge radius. Its face
is flat out to ``b = R - rho`` and then curves back along a quarter circle, so that at a distance ``r`` from
the axis it stands ``h(r) = rho - sqrt(rho^2 - (r - b)^2)`` behind the flat face (``h = 0`` for ``r <= b``,
``h = rho`` at the rim). The contact zone's gap along the axis is the skin's plus ``h`` at the rest
position, less the smallest such gap (the indentation's zero is where the rounded face first touches; on the
hemisphere, whose skin the face meets at the rim first, 0.08 mm in from the sharp rim's first point with
``rho = 0.25`` mm). That is the approximation of Sneddon's solution for a punch of any axisymmetric profile
(Sneddon 1965): the fillet's slope times the skin's radial displacement is neglected, which is small where the
slope is (the flat part and the fillet's start), not near the rim, where ``h'`` grows without bound; under
large deformation the skin's slide along the fillet is neglected alike (``h`` at the rest radius). The
pressure falls to zero before the rim instead of peaking at it: in Sneddon's solution the contact radius
``a`` grows with the depth towards ``R`` and reaches it only at infinite depth.

The sharp corner is singular: the small-strain pressure grows as ``1 / sqrt(R - r)`` at the rim, and under
finite strain the skin beside it has to wrap a corner of no radius, which is where large deformation's
elements invert first (``fem.effects.large_deformation``). ``rho = 0`` is the paper's punch exactly.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fem.effects.base import Effect, Parameter, Physics


class IndentorEdge(Effect):
    name = "indentor_edge"
    description = "the indentor's rim rounded with an edge radius (the flat face's sharp corner replaced by a fillet)"
    parameters = (
        Parameter(name="edge_radius_mm", unit="mm",
            description="radius of the fillet between the flat face and the side, at most the "
                        "indentor's radius",
            default=0.25, baseline=0.0, low=0.0, high=5.0),
    )
    revealed_by = ("force", "large indentation")

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        rho, R = float(values["edge_radius_mm"]), physics.phantom.indentor_radius_mm
        if rho > R:
            raise ValueError(f"effect {cls.name!r}, parameter 'edge_radius_mm': got {rho:g}; allowed: at most the "
                             f"indentor's radius, {R:g} mm (indentor_diameter_mm / 2)")
        return physics.set(cls.name, indentor_edge_radius_mm=rho)


def edge_setback(r: np.ndarray, radius_mm: float, edge_radius_mm: float) -> np.ndarray:
    """How far the indentor's face stands behind its flat plane at distances ``r`` from the axis (0 on the flat
    part; the fillet's quarter circle out to ``radius_mm``, where it is ``edge_radius_mm``; 0 everywhere for a
    sharp edge)."""
    r = np.asarray(r, dtype=float)
    if edge_radius_mm <= 0.0:
        return np.zeros_like(r)
    s = np.clip(r - (radius_mm - edge_radius_mm), 0.0, edge_radius_mm)
    return edge_radius_mm - np.sqrt(edge_radius_mm**2 - s**2)


def sneddon_rounded_punch(contact_radius_mm: float, radius_mm: float, edge_radius_mm: float,
                          plane_modulus_mpa: float) -> tuple[float, float]:
    """Depth (mm) and force (N) of a frictionless rigid punch with a rounded rim on an elastic half-space when
    its contact radius is ``a = contact_radius_mm`` (between the flat part's radius and the rim), by Sneddon's
    solution for an axisymmetric punch of profile ``h`` (Sneddon 1965, doi:10.1016/0020-7225(65)90019-4):
    ``depth = a int_0^a h'(r) / sqrt(a^2 - r^2) dr`` and ``force = 2 E* int_0^a r^2 h'(r) / sqrt(a^2 - r^2) dr``,
    ``E* = E / (1 - nu^2)`` (``plane_modulus_mpa``). The known answer the effect is verified against."""
    from scipy.integrate import quad

    a, R, rho = float(contact_radius_mm), float(radius_mm), float(edge_radius_mm)
    b = R - rho
    if not (0.0 < rho <= R and b < a < R):
        raise ValueError(f"contact_radius_mm: got {a:g}; allowed: between the flat part's radius {b:g} and the rim {R:g} mm")

    def slope(r: float) -> float:
        return (r - b) / math.sqrt(rho**2 - (r - b) ** 2)

    # (a - r)^(-1/2) by the quadrature's weight: sqrt(a^2 - r^2) = sqrt(a - r) sqrt(a + r)
    depth = a * quad(lambda r: slope(r) / math.sqrt(a + r), b, a, weight="alg", wvar=(0.0, -0.5))[0]
    force = 2.0 * plane_modulus_mpa * quad(lambda r: r**2 * slope(r) / math.sqrt(a + r), b, a, weight="alg", wvar=(0.0, -0.5))[0]
    return depth, force
