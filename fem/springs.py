"""How the support holds the phantom's back face: the elastic (Winkler) foundation's springs and the DOFs a
frictionless support holds (``fem.body`` builds the support from ``Physics.support_mode``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from skfem import BilinearForm, FacetBasis


def foundation_matrix(mesh, element, facets: np.ndarray, stiffness: float) -> sp.csr_matrix:  # noqa: ANN001
    """Winkler springs ``k int_support u . v ds`` on ``facets`` (interleaved vector DOFs ``3 s + i``)."""
    fb = FacetBasis(mesh, element, facets=facets, intorder=4)

    @BilinearForm
    def mass(u, v, w):  # noqa: ANN001, ANN202
        return u * v

    m = mass.assemble(fb).tocsr()
    return stiffness * sp.kron(m, sp.identity(3), format="csr")


def sliding_fixed_dofs(basis, support_facets: np.ndarray, normal_component: int) -> np.ndarray:  # noqa: ANN001
    """Vector DOFs held for a frictionless support: every normal component, plus the rigid-mode pins."""
    nodes = basis.get_dofs(support_facets).all()
    x = basis.doflocs[:, nodes]
    tangents = [i for i in range(3) if i != normal_component]
    centre = x.mean(axis=1)
    d = np.linalg.norm(x - centre[:, None], axis=0)
    pin = nodes[np.argmin(d)]
    # The second pin: the node furthest along the first tangent from the first, holding the second tangent.
    second = nodes[np.argmax(x[tangents[0]] - x[tangents[0], np.argmin(d)])]
    fixed = [3 * nodes + normal_component, [3 * pin + tangents[0], 3 * pin + tangents[1], 3 * second + tangents[1]]]
    return np.unique(np.concatenate([np.asarray(f, dtype=np.int64) for f in fixed]))
