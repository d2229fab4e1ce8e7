"""The FE field for ParaView: the mesh with its displacement, stress and materials as a VTK ``.vtu`` (meshio).

Point data ``displacement_mm`` is the final load step's displacement at the mesh vertices (phantom frame,
mm; with quadratic elements the vertex values, which are nodal values of the field). Cell data: ``material``
(0 skin, 1 gel, 2 target: ``fem.mesh.MATERIALS``), ``stress_mpa`` (the Cauchy stress of the linear-elastic
law, the baseline model's, at each element's mean displacement gradient; a symmetric 3 x 3 tensor in
ParaView's order xx, yy, zz, xy, yz, xz) and ``von_mises_mpa``. An effect that changes the material law
(``near_incompressible``, ``large_deformation``, ``viscoelastic``) is not in that stress: a comment at the
file's head (``<!-- targetmotion: {...} -->``) says so, with the effects that were on and the indentation.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from fem.assembly import lame_parameters, moduli
from fem.mesh import MATERIALS

VOIGT = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))
"""The six stress components in VTK's symmetric-tensor order."""


def element_gradients(basis, displacement: np.ndarray) -> np.ndarray:  # noqa: ANN001 - a scikit-fem Basis
    """``(n_elements, 3, 3)`` displacement gradients ``du_i/dx_j``, each the element's quadrature-weighted mean."""
    weights = basis.dx  # (n_elements, n_qp)
    grads = np.empty((basis.mesh.t.shape[1], 3, 3))
    for i in range(3):
        g = basis.interpolate(displacement[i]).grad  # (3, n_elements, n_qp)
        grads[:, i, :] = (np.einsum("jeq,eq->ej", g, weights) / weights.sum(axis=1)[:, None])
    return grads


def linear_stress(grads: np.ndarray, material: np.ndarray, young_mpa: np.ndarray, poisson: float) -> np.ndarray:
    """``(n, 3, 3)`` Cauchy stress ``lambda tr(eps) I + 2 mu eps`` of small strain ``eps = sym(grad u)``."""
    lam, mu = lame_parameters(young_mpa[material], poisson)
    eps = 0.5 * (grads + grads.transpose(0, 2, 1))
    trace = np.trace(eps, axis1=1, axis2=2)
    return lam[:, None, None] * trace[:, None, None] * np.eye(3) + 2.0 * mu[:, None, None] * eps


def von_mises(stress: np.ndarray) -> np.ndarray:
    dev = stress - np.trace(stress, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3.0
    return np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev))


def write_vtu(solution, path: str | os.PathLike[str]) -> Path:  # noqa: ANN001 - a fem.model.Solution
    """Write ``solution``'s mesh and final field to ``path`` (VTK XML unstructured grid), atomically."""
    import meshio

    if solution.displacement is None:
        raise ValueError("write_vtu: the solution holds no displacement field (solve with keep_field=True)")
    pm, result = solution.mesh, solution.result
    mesh = pm.mesh
    n = mesh.p.shape[1]
    grads = element_gradients(solution.basis, solution.displacement)
    stress = linear_stress(grads, pm.material.astype(int), moduli(result.params), result.params.poisson_ratio)
    effects = [e.name for e in result.config.effects]
    lawful = not set(effects) & {"near_incompressible", "large_deformation", "viscoelastic"}
    out = meshio.Mesh(
        points=mesh.p.T.copy(),
        cells=[("tetra", mesh.t.T.astype(np.int64))],
        point_data={"displacement_mm": solution.displacement[:, :n].T.copy()},
        cell_data={"material": [pm.material.astype(np.int32)],
                   "stress_mpa": [np.stack([stress[:, i, j] for i, j in VOIGT], axis=1)],
                   "von_mises_mpa": [von_mises(stress)]},
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        meshio.write(tmp, out, file_format="vtu")
        with open(tmp, "r+", encoding="utf-8") as fh:  # meshio has no string field data: a comment carries it
            text = fh.read()
        note = {"materials": list(MATERIALS), "effects": effects, "indentation_mm": result.final.indentation_mm,
                "stress_law": "linear elastic (the baseline law)" + ("" if lawful else "; the run's effects change the law, "
                                                                    "so this stress is not theirs")}
        text = text.replace("<VTKFile", f"<!-- targetmotion: {json.dumps(note)} -->\n<VTKFile", 1)
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
