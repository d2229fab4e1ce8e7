"""Skin rupture: the skin punctures when the indentor force or the skin's strain reaches a threshold, then
the indentor cuts in.

Model (a force-release model, the simplest that the paper's hemisphere data can test): up to the threshold
the phantom deforms as the baseline does. The skin punctures at whichever threshold is reached first: the
indentor force ``threshold_n``, or ``strain_threshold``, the largest principal strain of any skin element (from
the element's mean displacement gradient: the small strain, or under ``large_deformation`` the Green-Lagrange
strain; the paper's preliminary needle model deleted elements past such a strain limit). There the skin under
the indentor gives way; from then on the indentor advances into the tissue by cutting, and the tissue ahead of
its face carries only the cutting force, ``residual_fraction`` times the force at puncture (``threshold_n`` when
the force threshold is the one reached). So the force drops at puncture, the surface relaxes
back to the indentation that carries the cutting force, and the rest of the indentor's travel is
penetration (``StepResult.penetration_mm``). The target motion stops growing (residual fraction 1) or
falls (< 1), as the paper saw in the hemisphere between 4 and 6 mm. What it leaves out: the hole's loss of
stiffness and the needle shaft's friction along the cut (the paper's preliminary needle model deleted
elements; this is the release model of the same event).

The event is a ``fem.physics.RampEvent`` (``SkinRupture``), which the ramp (``fem.ramp``) watches. With
``large_deformation`` the model is the same (``fem.newton.NewtonSolver.locate`` and ``carry``): the face position
at which the force or the skin's strain reaches its threshold within its load step, and the one to which the
surface relaxes, are each found by Brent's method, every trial a Newton solve from the last converged state; the
released state is then held (no rate effect), the indentor cutting in. Frictionless, it is the large-deformation
state at that face position (``tests/test_effects.py``); with friction the unloading's own friction history
decides it, so the released state depends a little on the ramp's step, by which the face is drawn back (the
linear model releases in one step from the state before).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics
from fem.physics import RampEvent


class Rupture(Effect):
    name = "rupture"
    description = ("the skin punctures at an indentor-force or a skin-strain threshold; past it the indentor cuts in "
                   "at a residual force")
    parameters = (
        Parameter(name="threshold_n", unit="N",
            description="indentor force at which the skin punctures",
            default=0.4, baseline=math.inf, low=0.001, high=math.inf),
        Parameter(name="strain_threshold", unit="1",
            description="largest principal strain of a skin element at which the skin punctures "
                        "(small strain; Green-Lagrange with large_deformation; a gravity preload's"
                        " included); given without threshold_n, the force threshold is off",
            default=math.inf, baseline=math.inf, low=1e-4, high=math.inf),
        Parameter(name="residual_fraction", unit="1",
            description="cutting force after puncture, as a fraction of the force at puncture",
            default=0.5, baseline=1.0, low=0.0, high=1.0),
    )
    revealed_by = ("force", "large indentation")
    diagnosis = DiagnosisGrid(parameter="threshold_n", values=(0.05, 0.08, 0.12, 0.18, 0.25, 0.32, 0.4, 0.5, 0.62, 0.77, 1.0, 1.5),
                              fixed={"residual_fraction": 0.5}, threshold=True, held_at=(0.05, 0.12, 0.25, 0.4))

    @classmethod
    def resolve(cls, given: Mapping[str, Any]) -> dict[str, float | str]:
        """As every effect's, except that a (finite) strain threshold given alone switches the force threshold off
        (the skin then punctures at its strain only)."""
        values = super().resolve(given)
        if "strain_threshold" in given and "threshold_n" not in given and math.isfinite(values["strain_threshold"]):
            values["threshold_n"] = math.inf
        return values

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return math.isinf(values["threshold_n"]) and math.isinf(values["strain_threshold"])

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        return physics.add_event(cls.name, SkinRupture(float(values["threshold_n"]), float(values["strain_threshold"]),
                                                       float(values["residual_fraction"])))


class SkinRupture(RampEvent):
    """The skin's puncture at the nearer of a force and a skin-strain threshold; after it the tissue carries
    ``residual_fraction`` of the force at puncture."""

    def __init__(self, threshold_n: float, strain_threshold: float, residual_fraction: float) -> None:
        self.threshold_n, self.strain_threshold, self.residual_fraction = threshold_n, strain_threshold, residual_fraction
        self.needs_strain = math.isfinite(strain_threshold)

    def excess(self, force_n: float, strain: float) -> float:
        """How far past the nearer of the two thresholds a state is, as a fraction of it: ``>= 0`` once either the
        force or the skin's strain has reached its threshold (``-1`` when both are off). Within a load step it grows
        with the indentation as the force and, under a rising indentation, the skin's largest strain do."""
        terms = [-1.0]
        if math.isfinite(self.threshold_n):
            terms.append(force_n / self.threshold_n - 1.0)
        if math.isfinite(self.strain_threshold):
            terms.append(strain / self.strain_threshold - 1.0)
        return max(terms)

    def after(self, force_n: float) -> float:
        return self.residual_fraction * force_n

    def outputs(self, at_mm: float, force_n: float, strain: tuple[float, Any] | None) -> dict[str, Any]:
        """Where it ruptured (the face position), the force there and, with the strain threshold on, the skin's
        largest strain and its element's reference centroid (mm)."""
        out: dict[str, Any] = {"rupture_indentation_mm": float(at_mm), "rupture_force_n": float(force_n)}
        if strain is not None:
            out["rupture_skin_strain"] = float(strain[0])
            out["rupture_skin_strain_at_mm"] = [float(c) for c in strain[1]]
        return out

    def check_preloaded(self, strain: float) -> None:
        limit = self.strain_threshold
        if strain >= limit:
            raise ValueError(f"effect 'rupture', parameter 'strain_threshold': got {limit:g}, but the skin's largest principal "
                             f"strain under the preloads (its own weight) is already {strain:.6g} before the indentor touches it; allowed: "
                             f"above {strain:.6g}")
