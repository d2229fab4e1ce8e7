"""The mean-dilatation bulk term: a Poisson ratio up to 0.4999 without volumetric locking.

A displacement formulation locks as ``nu -> 0.5``: the volumetric term ``lambda int div u div v`` asks the
quadratic field to be divergence-free at every quadrature point, more constraints than the mesh can meet.
The bulk stiffness beyond the baseline's is enforced on each element's *mean* dilatation only,

    K = K(lambda_0, mu) + sum_e (lambda - lambda_0) V_e  bbar_e^T bbar_e,   bbar_e = (1/V_e) int_e div N,

which is the P2/P0 mixed (u-p) element with its discontinuous pressure condensed out element by element
(the mean-dilatation method, Nagtegaal, Parks & Rice 1974; Hughes 1980's B-bar), stable for quadratic
tetrahedra and symmetric positive definite, so the condensed contact solve is unchanged.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from skfem import Basis

from fem.assembly import mean_shape_gradients


def mean_dilatation_operator(basis: Basis, elements: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """``(Bbar, V)``: row ``e`` of ``Bbar`` is element ``e``'s mean divergence operator on the interleaved
    vector DOFs, ``V`` the element volumes, for the given ``elements``."""
    elements = np.asarray(elements)
    vol = np.asarray(basis.dx)[elements].sum(axis=1)
    mean_grad = mean_shape_gradients(basis, elements)  # (ne, nloc, 3)
    dofs = basis.element_dofs[:, elements].T  # (ne, nloc)
    cols = (3 * dofs[:, :, None] + np.arange(3)).reshape(elements.size, -1)
    rows = np.repeat(np.arange(elements.size), cols.shape[1])
    B = sp.csr_matrix((mean_grad.reshape(-1), (rows, cols.ravel())), shape=(elements.size, 3 * basis.N))
    return B, vol


def volumetric_stiffness(basis: Basis, elements: np.ndarray, extra_lambda: np.ndarray) -> sp.csr_matrix:
    """``sum_e extra_lambda_e V_e bbar_e^T bbar_e`` over ``elements``."""
    B, vol = mean_dilatation_operator(basis, elements)
    return (B.T @ sp.diags(np.asarray(extra_lambda) * vol) @ B).tocsr()
