"""Where things are: the phantom's solids, the indentor axis, the target and the support, from the params.

Coordinates in mm. The image plane (the ultrasound transducer's plane in the paper) is ``y = 0``; it contains
the indentor axis. In-plane target motion has a lateral component ``u`` (along ``lateral``) and an axial
component ``v`` (along ``axis``, positive away from the indentor); ``w`` (along ``y``) is out of plane.

- cube: gel ``[-20, 20] x [-20, 20] x [0, 40]``, skin ``z in [40, 40 + t]`` on top, indented along ``-z``
  at ``x = entry_mm`` on the face's centre line; the back face ``z = 0`` is supported. Partial support frees the back face where
  ``x > x_cut``, the removed fraction of its area on the ``+x`` side.
- hemisphere: gel ``|x| <= 50``, ``z >= 0`` (centre at the origin, flat base on ``z = 0``), skin shell from
  50 to ``50 + t``, indented horizontally along ``-x`` at height ``20 + entry_mm`` mm; the base is supported. Partial
  support frees the base where ``x < x_cut`` (the far side from the indentor), by area fraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fem.params import CUBE_SIZE_MM, HEMISPHERE_INDENT_HEIGHT_MM, HEMISPHERE_RADIUS_MM, PhantomParams


@dataclass(frozen=True)
class PhantomGeometry:
    """The placed phantom: everything the mesher, the contact and the tracking need to agree on."""

    geometry: str
    skin_thickness_mm: float
    axis: np.ndarray
    """Unit vector of indentor travel (into the phantom)."""
    lateral: np.ndarray
    """Unit vector of the image plane's lateral direction (along which ``offset_mm`` shifts the target)."""
    axis_origin: np.ndarray
    """Where the indentor axis pierces the outer skin surface (the needle's entry point)."""
    reference_origin: np.ndarray
    """Where the reference line (``entry_mm = 0``) pierces it: the target's depth and offset are measured from here."""
    first_contact: np.ndarray
    """The point of the outer surface that the indentor face touches first (the indentation's zero)."""
    indentor_radius_mm: float
    target_center: np.ndarray
    target_radius_mm: float
    support_cut_mm: float | None
    """Partial support boundary (``x`` coordinate) on the supported face, ``None`` for full support."""
    symmetric_x: bool
    """Whether the problem is mirror-symmetric about ``x = 0`` too (cube, centred, fully supported)."""

    @property
    def out_of_plane(self) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0])

    def initial_gap(self, points: np.ndarray) -> np.ndarray:
        """Distance along the axis from the indentor face at first contact to surface ``points`` (n, 3)."""
        return (np.asarray(points) - self.first_contact) @ self.axis

    def radial_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of ``points`` (n, 3) from the indentor axis."""
        rel = np.asarray(points) - self.axis_origin
        return np.linalg.norm(rel - np.outer(rel @ self.axis, self.axis), axis=1)


def _segment_cut(radius: float, fraction: float) -> float:
    """Chord position ``c`` such that the part of a disc with ``x < c`` holds ``fraction`` of its area."""

    def area_below(c: float) -> float:
        # Area of {x < c} in a disc of radius R, normalised.
        s = c / radius
        return (math.asin(s) + s * math.sqrt(1.0 - s * s) + 0.5 * math.pi) / math.pi

    from scipy.optimize import brentq  # deferred: SciPy's optimisers take a tenth of a second to import

    return brentq(lambda c: area_below(c) - fraction, -radius, radius)


def phantom_geometry(p: PhantomParams) -> PhantomGeometry:
    t, R = p.skin_thickness_mm, p.indentor_radius_mm
    e = p.entry_mm
    if p.geometry == "cube":
        half = 0.5 * CUBE_SIZE_MM
        top = CUBE_SIZE_MM + t
        axis = np.array([0.0, 0.0, -1.0])
        lateral = np.array([1.0, 0.0, 0.0])
        reference = np.array([0.0, 0.0, top])
        origin = reference + e * lateral
        first = origin.copy()
        cut = half - CUBE_SIZE_MM * p.support_removed_fraction if p.support == "partial" else None
        symmetric_x = p.offset_mm == 0.0 and p.support == "full" and e == 0.0
    else:
        h0, outer = HEMISPHERE_INDENT_HEIGHT_MM, HEMISPHERE_RADIUS_MM + t
        h = h0 + e
        axis = np.array([-1.0, 0.0, 0.0])
        lateral = np.array([0.0, 0.0, 1.0])
        reference = np.array([math.sqrt(outer**2 - h0**2), 0.0, h0])
        origin = np.array([math.sqrt(outer**2 - h**2), 0.0, h])
        # The face's rim point nearest the pole's axis (lowest, at y = 0) lies furthest out: it touches first.
        first = np.array([math.sqrt(outer**2 - (h - R) ** 2), 0.0, h - R])
        cut = _segment_cut(HEMISPHERE_RADIUS_MM, p.support_removed_fraction) if p.support == "partial" else None
        symmetric_x = False
    center = reference + p.target_depth_mm * axis + p.offset_mm * lateral
    return PhantomGeometry(
        geometry=p.geometry,
        skin_thickness_mm=t,
        axis=axis,
        lateral=lateral,
        axis_origin=origin,
        reference_origin=reference,
        first_contact=first,
        indentor_radius_mm=R,
        target_center=center,
        target_radius_mm=p.target_radius_mm,
        support_cut_mm=cut,
        symmetric_x=symmetric_x,
    )
