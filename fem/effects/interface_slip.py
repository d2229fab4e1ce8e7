"""Interface slip: the target bonded to the gel (baseline) or sliding in its cavity.

The mesh is split along the target's surface (the target elements get their own copies of the interface
nodes, and so of the P2 edge DOFs). Across the split the normal displacement stays continuous (no gap, no
overlap: a bilateral, frictionless contact, exact by elimination: the target side's normal component is the
gel side's) and the tangential jump ``[u_t]`` is resisted by a shear stiffness ``k`` (N/mm per mm^2):
energy ``k/2 int |[u_t]|^2 ds``. ``k = inf`` is the bonded baseline (then nothing is split); small ``k`` is
free sliding. The normal at a node is the target sphere's radial direction, which lets the target spin
freely in its cavity when ``k = 0``, so the lower bound of ``k`` is positive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics


class InterfaceSlip(Effect):
    name = "interface_slip"
    description = "the target bonded to the gel or sliding in its cavity (normal contact kept, tangential shear stiffness)"
    parameters = (
        Parameter(name="shear_stiffness", unit="N/mm^3",
            description="tangential stiffness of the target/gel interface per unit area",
            default=1e-5, baseline=math.inf, low=1e-7, high=math.inf),
    )
    revealed_by = ("misalignment",)
    diagnosis = DiagnosisGrid(parameter="shear_stiffness", values=(1e-6, 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 1e-2))

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return math.isinf(values["shear_stiffness"])

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        return physics.set(cls.name, interface_shear_stiffness=float(values["shear_stiffness"]))
