"""One FE run: the phantom's physics resolved from its effects, then the ramp (``fem.ramp``) with the step
solver the physics asks for: the condensed linear one (``fem.condensed``) or, under finite strain, Newton's
(``fem.newton``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skfem import Basis

from fem.condensed import CondensedSolver
from fem.effects import resolve_physics
from fem.mesh import PhantomMesh
from fem.newton import NewtonSolver
from fem.params import ModelConfig, PhantomParams
from fem.ramp import DIM, TRACKED_POINTS, image_frame, run, step_record, tracked_points
from fem.result import FEResult
from fem.threads import fe_threads

__all__ = ["DIM", "TRACKED_POINTS", "Solution", "image_frame", "simulate", "solve", "step_record", "tracked_points"]


@dataclass(frozen=True)
class Solution:
    """An FE result together with the mesh and the final displacement field (for figures)."""

    result: FEResult
    mesh: PhantomMesh
    basis: Basis
    displacement: np.ndarray | None
    """(3, n_scalar_dofs) displacement at the last load step, global components; ``None`` if not kept."""


def solve(params: PhantomParams, config: ModelConfig | None = None, *, keep_field: bool = True) -> Solution:
    """Run the FE model of ``params`` under ``config``; raise ``FEError`` if meshing or solving fails. OpenBLAS is
    held to one thread meanwhile (``fem.threads``)."""
    config = config or ModelConfig()
    physics = resolve_physics(params, config)
    finite = physics.large_deformation
    with fe_threads():
        result, pm, basis, field = run(params, physics, config, NewtonSolver if finite else CondensedSolver, keep_field,
                                       assembles_stiffness=not finite)
    return Solution(result, pm, basis, field)


def simulate(params: PhantomParams, config: ModelConfig | None = None) -> FEResult:
    """The FE result of ``params`` under ``config`` (no field kept)."""
    return solve(params, config, keep_field=False).result
