"""A gel that stiffens with depth: ``E(d) = E0 (1 + g d)``, ``d`` the depth below the skin's inner surface
(the cube's gel face at z = 40 mm; the hemisphere's inner sphere, r = 50 mm).

Gelatine and agar phantoms set from the outside in and their scatterers settle while they set, so a
phantom's gel is rarely uniform; a modulus that grows with depth is the first-order model of that. ``E0`` is
the phantom's gel modulus (``gel_modulus_kpa``, the value at the skin); ``g`` (1/mm) is this effect's one
parameter, ``0`` the uniform gel of the baseline model. The Poisson ratio stays the phantom's.

The effect acts through the core's stiffness extension point (``Physics.add_stiffness``): the model
assembles the uniform gel as always, and this term adds the increment ``E0 g d(x)`` over the gel's elements,
integrated at the quadrature points (the depth varies inside an element). The stiffness is linear in the
modulus, so the sum is exactly the graded gel's stiffness.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from skfem import Basis, BilinearForm, ElementVector
from skfem.helpers import ddot, sym_grad, trace

from fem.effects import DiagnosisGrid, Effect, Parameter, Physics
from fem.mesh import MATERIALS
from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM

GEL = MATERIALS.index("gel")


class GradedGel(Effect):
    name = "graded_gel"
    description = "the gel's Young's modulus grows linearly with depth below the skin: E(d) = E0 (1 + g d)"
    parameters = (
        Parameter(name="gradient_per_mm", unit="1/mm",
                  description="relative growth of the gel's modulus per mm of depth below the skin's inner surface",
                  default=0.02, baseline=0.0, low=0.0, high=0.1),
    )
    revealed_by = ("force", "large indentation")
    incompatible = {"large_deformation": "its term is a linear-elastic stiffness; the Newton solver assembles its own",
                    "near_incompressible": "its increment keeps the phantom's Poisson ratio, not the near-incompressible gel's",
                    "viscoelastic": "its increment is elastic: it would not relax with the gel"}
    diagnosis = DiagnosisGrid(parameter="gradient_per_mm", values=(0.005, 0.01, 0.02, 0.04, 0.07, 0.1))

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        g = float(values["gradient_per_mm"])
        if g == 0.0:
            return physics  # the baseline exactly: no term at all
        p = physics.phantom
        e0 = 1e-3 * p.gel_modulus_kpa  # MPa

        def term(pm: Any, basis: Basis, _physics: Physics) -> Any:
            hemisphere = pm.geometry.geometry == "hemisphere"

            def modulus_increment(x: np.ndarray) -> np.ndarray:  # x: (3, elements, points), mm
                depth = HEMISPHERE_RADIUS_MM - np.linalg.norm(x, axis=0) if hemisphere else CUBE_SIZE_MM - x[2]
                return e0 * g * np.maximum(depth, 0.0)

            return elastic_increment(pm.mesh, basis.elem, np.flatnonzero(pm.material == GEL), modulus_increment,
                                     p.poisson_ratio)

        return physics.add_stiffness(cls.name, term)


def elastic_increment(mesh: Any, elem: Any, elements: np.ndarray, modulus: Any, poisson_ratio: float) -> Any:
    """The isotropic linear-elastic stiffness of a modulus field ``modulus(x)`` (MPa) over ``elements``, at
    constant Poisson ratio, as a ``(3 N, 3 N)`` matrix on ``mesh`` with the vector version of ``elem``."""
    vbasis = Basis(mesh, ElementVector(elem), elements=elements)
    lam_per_e = poisson_ratio / ((1 + poisson_ratio) * (1 - 2 * poisson_ratio))
    mu_per_e = 1 / (2 * (1 + poisson_ratio))

    @BilinearForm
    def form(u, v, w):  # noqa: ANN001, ANN202
        e = modulus(w.x)
        eu, ev = sym_grad(u), sym_grad(v)
        return e * (lam_per_e * trace(eu) * trace(ev) + 2 * mu_per_e * ddot(eu, ev))

    return form.assemble(vbasis)
