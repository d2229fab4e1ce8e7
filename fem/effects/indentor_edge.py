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
elements invert first (``fem.newton``). ``rho = 0`` is the paper's punch exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics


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
    diagnosis = DiagnosisGrid(parameter="edge_radius_mm", values=(0.1, 0.25, 0.5, 1.0))

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        rho, R = float(values["edge_radius_mm"]), physics.phantom.indentor_radius_mm
        if rho > R:
            raise ValueError(f"effect {cls.name!r}, parameter 'edge_radius_mm': got {rho:g}; allowed: at most the "
                             f"indentor's radius, {R:g} mm (indentor_diameter_mm / 2)")
        return physics.set(cls.name, indentor_edge_radius_mm=rho)
