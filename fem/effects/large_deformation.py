"""Large deformation: geometric nonlinearity with a compressible neo-Hookean material (total Lagrangian).

Each material keeps its Young's modulus and Poisson ratio through the Lamé parameters of the strain energy

    W(F) = mu/2 (I_1 - 3) - mu ln J + lambda/2 (ln J)^2,   P = mu (F - F^-T) + lambda ln J F^-T,

which linearises to the baseline's linear elasticity, so a small indentation gives the baseline's answer
(``fem.hyperelastic``). Every load step of the ramp (``fem.ramp``) is solved by Newton's method with the
contact in it (``fem.newton``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Physics


class LargeDeformation(Effect):
    name = "large_deformation"
    description = "geometric nonlinearity: compressible neo-Hookean material, total Lagrangian, Newton per load step"
    revealed_by = ("large indentation", "force")
    diagnosis = DiagnosisGrid(parameter=None, values=(None,))
    cost = "nonlinear"
    incompatible = {
        "viscoelastic": "finite-strain viscoelasticity is not implemented (the Prony integrator is linear)",
        "near_incompressible": "the mean-dilatation formulation is linear; a finite-strain mixed element is not implemented",
        "interface_slip": "the interface tie is linearised about the reference configuration",
    }

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return False

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        return physics.set(cls.name, large_deformation=True)
