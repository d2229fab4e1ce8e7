"""The skin's largest principal strain, element by element: what a rupture at a strain threshold watches."""

from __future__ import annotations

import numpy as np
from skfem import Basis

from fem.assembly import mean_shape_gradients
from fem.mesh import MATERIALS


class SkinStrain:
    """The largest principal strain over the skin's elements, each from its mean displacement gradient
    ``G = (1/V) int grad u dV``: the small strain ``sym(G)``, or (``large=True``) the Green-Lagrange strain
    ``(F^T F - I)/2`` of ``F = I + G``."""

    def __init__(self, basis: Basis, material: np.ndarray, large: bool = False) -> None:
        self.elements = np.flatnonzero(np.asarray(material) == MATERIALS.index("skin"))
        if not self.elements.size:
            raise ValueError("SkinStrain: the mesh has no skin element")
        self._mean_grads = mean_shape_gradients(basis, self.elements)  # (n_skin, nloc, 3)
        self._dofs = basis.element_dofs.T[self.elements]  # (n_skin, nloc)
        self.large = large
        self._centroids = basis.mesh.p[:, basis.mesh.t[:, self.elements]].mean(axis=1).T  # (n_skin, 3)

    def principal(self, u: np.ndarray) -> np.ndarray:
        """(n_skin,) each skin element's largest principal strain, for ``u`` of shape (n_scalar, 3)."""
        G = np.einsum("eai,eaJ->eiJ", np.asarray(u)[self._dofs], self._mean_grads)
        E = 0.5 * (G + G.transpose(0, 2, 1))
        if self.large:
            E = E + 0.5 * np.einsum("ekI,ekJ->eIJ", G, G)
        return np.linalg.eigvalsh(E)[:, -1]

    def largest(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """The largest principal strain over the skin and its element's reference centroid (mm)."""
        values = self.principal(u)
        at = int(np.argmax(values))
        return float(values[at]), self._centroids[at]
