"""Skin rupture: the skin punctures when the indentor force reaches a threshold, then the indentor cuts in.

Model (a force-release model, the simplest that the paper's hemisphere data can test): up to the threshold
the phantom deforms as the baseline does. At the threshold the skin under the indentor gives way; from
then on the indentor advances into the tissue by cutting, and the tissue ahead of its face carries only the
cutting force, ``residual_fraction x threshold_n``. So the force drops at puncture, the surface relaxes
back to the indentation that carries the cutting force, and the rest of the indentor's travel is
penetration (``StepResult.penetration_mm``). The target motion stops growing (residual fraction 1) or
falls (< 1), as the paper saw in the hemisphere between 4 and 6 mm. What it leaves out: the hole's loss of
stiffness and the needle shaft's friction along the cut (the paper's preliminary needle model deleted
elements; this is the release model of the same event).

With ``large_deformation`` the model is the same (``fem.effects.large_deformation.Release``): the face position
at which the force reaches the threshold within its load step, and the one to which the surface relaxes, are
each found by Brent's method, every trial a Newton solve from the last converged state; the released state is
then held (no rate effect), the indentor cutting in. Frictionless, it is the large-deformation state at that
face position (``tests/test_effects.py``); with friction the unloading's own friction history decides it, so
the released state depends a little on the ramp's step, by which the face is drawn back (the linear model
releases in one step from the state before).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import Effect, Parameter, Physics


class Rupture(Effect):
    name = "rupture"
    description = "the skin punctures at an indentor-force threshold; past it the indentor cuts in at a residual force"
    parameters = (
        Parameter("threshold_n", "N", "indentor force at which the skin punctures", 0.4, math.inf, 0.001, math.inf),
        Parameter("residual_fraction", "1", "cutting force after puncture, as a fraction of the threshold", 0.5, 1.0, 0.0, 1.0),
    )
    revealed_by = ("force", "large indentation")

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return math.isinf(values["threshold_n"])

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        return physics.set(cls.name, rupture_threshold_n=float(values["threshold_n"]),
                           rupture_residual_fraction=float(values["residual_fraction"]))
