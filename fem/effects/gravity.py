"""Gravity: the phantom's weight as a body force (density times g along -z), applied before indentation.

Both phantoms rest on their supported face with ``z`` up. The preload is solved first and the indentation
starts from the preloaded state, with the indentor placed against the skin; target motion is reported
relative to the preloaded state, as an image sequence would see it. In the linear model the two load cases
superpose and the contact geometry is the reference one, so gravity cancels out of the reported motion
exactly (a test shows it); it matters with ``large_deformation``, where the preload changes the geometry and
the tangent stiffness, and to a rupture at a skin strain (``fem.effects.rupture``), whose strain includes the
preload's. The preload's own target displacement is reported either way
(``effect_outputs["gravity_target_displacement_mm"]``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics

G_M_S2 = 9.81
KG_M3_TO_N_MM3 = G_M_S2 * 1e-9
"""Weight density: (kg/m^3) x g -> N/m^3 -> N/mm^3."""


class Gravity(Effect):
    name = "gravity"
    description = "the phantom's own weight (body force) applied as a preload before the indentation"
    parameters = (
        Parameter(name="density_kg_m3", unit="kg/m^3",
            description="mass density of every material",
            default=1000.0, baseline=0.0, low=0.0, high=3000.0),
    )
    revealed_by = ("large indentation", "boundary case")
    diagnosis = DiagnosisGrid(parameter="density_kg_m3", values=(500.0, 2000.0))

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        w = float(values["density_kg_m3"]) * KG_M3_TO_N_MM3
        return physics.add_preload(cls.name, BodyForce((0.0, 0.0, -w))) if w > 0 else physics


class BodyForce:
    """A uniform body force (N/mm^3) as a preload (``Physics.add_preload``): its consistent nodal loads."""

    def __init__(self, force: tuple[float, float, float]) -> None:
        self.force = tuple(float(c) for c in force)

    def __call__(self, pm, basis, physics) -> np.ndarray:  # noqa: ANN001 - a PhantomMesh, a skfem Basis, a Physics
        return body_force_vector(basis, self.force)


def body_force_vector(basis, force: tuple[float, float, float]) -> np.ndarray:  # noqa: ANN001 - a skfem Basis
    """Consistent nodal loads (interleaved ``3 s + i``) of a uniform body force on ``basis``' mesh."""
    from skfem import LinearForm  # deferred: the declarations load with fem.params, before any FE import

    @LinearForm
    def one(v, w):  # noqa: ANN001, ANN202
        return v

    scalar = one.assemble(basis)
    return (scalar[:, None] * np.asarray(force)[None, :]).ravel()
