"""The indentor's face: a flat punch whose rim may be rounded, and the closed form it is verified against.

A flat-ended cylinder of radius ``R`` whose edge is a fillet of radius ``rho``: flat out to ``b = R - rho``,
then a quarter circle, so that at a distance ``r`` from the axis the face stands
``h(r) = rho - sqrt(rho^2 - (r - b)^2)`` behind its flat plane (``h = 0`` for ``r <= b``, ``h = rho`` at the
rim). The contact zone (``fem.contact_zone``) adds ``h`` to the skin's gap along the axis at the rest
position: Sneddon's approximation for a punch of any axisymmetric profile (the fillet's slope times the
skin's radial displacement neglected).
"""

from __future__ import annotations

import math

import numpy as np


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
