"""Vectorised assembly of the linear-elastic stiffness, split so that moduli never force a reassembly.

For an isotropic material the element stiffness is linear in the Lamé parameters,

    K_e = lambda_e * A_e + mu_e * B_e,
    A_e[(a,i),(b,j)] = int  d_i N_a  d_j N_b,
    B_e[(a,i),(b,j)] = int  delta_ij grad N_a . grad N_b + d_j N_a d_i N_b,

so the global matrix is ``sum_m lambda_m A_m + mu_m B_m`` over the materials ``m``. ``ElasticOperator``
computes the six CSR data arrays of ``A_m`` and ``B_m`` once per mesh, on one shared sparsity pattern, and
``stiffness(E, nu)`` is then a few vector additions. The integrals use scikit-fem's basis (gradients and
quadrature weights); only the loop over local basis pairs is replaced by one ``einsum``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import Basis, BilinearForm, ElementTetP1, ElementTetP2, ElementVector, MeshTet
from skfem.helpers import ddot, sym_grad, trace

logger = logging.getLogger(__name__)

DIM = 3


def lame_parameters(E: np.ndarray | float, nu: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Lamé's ``lambda`` and ``mu`` from Young's modulus and Poisson's ratio."""
    E, nu = np.asarray(E, dtype=float), np.asarray(nu, dtype=float)
    return E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)), E / (2.0 * (1.0 + nu))


def moduli(p) -> np.ndarray:  # noqa: ANN001 - a fem.params.PhantomParams
    """Young's moduli (MPa) of the materials, in ``fem.mesh.MATERIALS`` order (skin, gel, target)."""
    return np.array([p.skin_modulus_mpa, 1e-3 * p.gel_modulus_kpa, p.target_modulus_mpa])


def scalar_element(order: int):  # noqa: ANN201 - a scikit-fem element
    if order == 1:
        return ElementTetP1()
    if order == 2:
        return ElementTetP2()
    raise ValueError(f"element_order: got {order!r}; allowed: 1 or 2")


def scalar_basis(mesh: MeshTet, order: int) -> Basis:
    """The scalar basis of every stiffness and tangent: elements of ``order``, quadrature exact for the
    linear stiffness (degree ``2 (order - 1)``)."""
    return Basis(mesh, scalar_element(order), intorder=2 * (order - 1))


@dataclass(frozen=True)
class ElasticOperator:
    """Material-split stiffness of one mesh: ``K = sum_m lambda_m A[m] + mu_m B[m]``."""

    basis: Basis
    """The scalar basis; vector DOF ``3 s + i`` is component ``i`` at scalar DOF ``s`` (``ElementVector``'s
    numbering)."""
    block_ptr: np.ndarray
    block_cols: np.ndarray
    lam_data: np.ndarray
    """(n_materials, n_blocks, 3, 3): BSR data of ``A_m``."""
    mu_data: np.ndarray
    """(n_materials, n_blocks, 3, 3): BSR data of ``B_m``."""

    @property
    def ndofs(self) -> int:
        return DIM * self.basis.N

    def stiffness(self, lam: np.ndarray, mu: np.ndarray) -> sp.csr_matrix:
        """The global stiffness for per-material Lamé parameters ``lam``, ``mu`` (n_materials,)."""
        lam, mu = np.asarray(lam, dtype=float), np.asarray(mu, dtype=float)
        n = self.lam_data.shape[0]
        if lam.shape != (n,) or mu.shape != (n,):
            raise ValueError(f"stiffness: expected {n} Lamé parameters per material, got {lam.shape} and {mu.shape}")
        data = np.tensordot(lam, self.lam_data, axes=1) + np.tensordot(mu, self.mu_data, axes=1)
        return sp.bsr_matrix((data, self.block_cols, self.block_ptr), shape=(self.ndofs, self.ndofs)).tocsr()


def shape_gradients(basis: Basis) -> np.ndarray:
    """The scalar shape functions' gradients at the quadrature points: (nloc, 3, n_elements, nq)."""
    return np.stack([np.asarray(phi[0].grad) for phi in basis.basis], axis=0)


def mean_shape_gradients(basis: Basis, elements: np.ndarray) -> np.ndarray:
    """Each of ``elements``' shape-function gradients averaged over the element, ``(1/V) int grad N_a dV``:
    (n, nloc, 3); with the element's DOF values, its mean displacement gradient."""
    elements = np.asarray(elements)
    w = np.asarray(basis.dx)[elements]  # (n, nq)
    return np.einsum("aieq,eq->eai", shape_gradients(basis)[:, :, elements, :], w) / w.sum(axis=1)[:, None, None]


@dataclass(frozen=True)
class BlockPattern:
    """The sparsity of a vector field on ``basis``: the scalar DOF pairs, each a 3 x 3 block (vector DOF
    ``3 s + i``, as in ``ElementVector``), and where each element's local pair ``(a, b)`` lands."""

    block_ptr: np.ndarray
    block_cols: np.ndarray
    position: np.ndarray
    """(ne * nloc * nloc,): block index of element ``e``'s local pair ``(a, b)``, in ``(e, a, b)`` order."""
    n: int
    """Number of scalar DOFs."""

    @property
    def n_blocks(self) -> int:
        return self.block_cols.size

    @classmethod
    def of(cls, sbasis: Basis) -> BlockPattern:
        # Sort only the scalar pairs, then scatter the blocks.
        sdofs = sbasis.element_dofs.T  # (ne, nloc)
        ns, nloc = sbasis.N, sdofs.shape[1]
        keys = (np.repeat(sdofs, nloc, axis=1).astype(np.int64) * ns + np.tile(sdofs, (1, nloc))).ravel()
        unique_keys, position = np.unique(keys, return_inverse=True)
        block_cols = (unique_keys % ns).astype(np.int32)
        block_ptr = np.searchsorted(unique_keys // ns, np.arange(ns + 1)).astype(np.int32)
        return cls(block_ptr, block_cols, position, ns)

    def scatter(self, material: np.ndarray | None = None, n_materials: int = 1) -> sp.csr_matrix:
        """Sums every element's blocks into their place in the pattern, one copy per material."""
        n_entries = self.position.size
        nloc2 = n_entries // (1 if material is None else material.size)
        mat = np.zeros(n_entries, dtype=np.int64) if material is None else np.repeat(np.asarray(material, dtype=np.int64), nloc2)
        row = self.position + self.n_blocks * mat
        return sp.csr_matrix((np.ones(n_entries), (row, np.arange(n_entries))), shape=(n_materials * self.n_blocks, n_entries))

    def matrix(self, blocks: np.ndarray) -> sp.csr_matrix:
        """The CSR matrix of the summed ``(n_blocks, 3, 3)`` blocks."""
        return sp.bsr_matrix((blocks, self.block_cols, self.block_ptr), shape=(DIM * self.n, DIM * self.n)).tocsr()


def elastic_operator(mesh: MeshTet, material: np.ndarray, n_materials: int, order: int = 2) -> ElasticOperator:
    """Assemble the material-split stiffness on ``mesh`` with elements of the given ``order``.

    ``material`` holds each element's material index in ``range(n_materials)``.
    """
    material = np.asarray(material)
    if material.shape != (mesh.t.shape[1],):
        raise ValueError(f"material: expected one index per element ({mesh.t.shape[1]}), got shape {material.shape}")
    sbasis = scalar_basis(mesh, order)
    # Gradients of the scalar shape functions at the quadrature points: (n_elements, n_points, n_local, 3).
    grads = shape_gradients(sbasis)  # (nloc, 3, ne, nq)
    grads = grads.transpose(2, 3, 0, 1)
    dx = np.asarray(sbasis.dx)  # (ne, nq): weights times |det J|
    # M[e, a, i, b, j] = int d_i N_a d_j N_b
    m = np.einsum("eq,eqai,eqbj->eaibj", dx, grads, grads, optimize=True)
    nloc = grads.shape[2]
    ne = m.shape[0]
    a_e = m.reshape(ne, nloc * DIM, nloc * DIM)
    lap = np.einsum("eaibi->eab", m)
    b_e = np.einsum("eab,ij->eaibj", lap, np.eye(DIM)) + m.transpose(0, 1, 4, 3, 2)
    b_e = b_e.reshape(ne, nloc * DIM, nloc * DIM)
    del m, lap

    n_entries = ne * nloc * nloc
    pattern = BlockPattern.of(sbasis)
    scatter = pattern.scatter(material, n_materials)
    data = {}
    for name, ke in (("lam", a_e), ("mu", b_e)):
        # (ne, a, i, b, j) -> (ne, a, b, i, j): one 3 x 3 block per local pair (a, b).
        kb = ke.reshape(ne, nloc, DIM, nloc, DIM).transpose(0, 1, 3, 2, 4).reshape(n_entries, DIM * DIM)
        data[name] = (scatter @ kb).reshape(n_materials, pattern.n_blocks, DIM, DIM)
    logger.debug("assembled %d elements, %d DOFs, %d blocks", ne, DIM * sbasis.N, pattern.n_blocks)
    return ElasticOperator(sbasis, pattern.block_ptr, pattern.block_cols, data["lam"], data["mu"])


def naive_stiffness(mesh: MeshTet, E_element: np.ndarray, nu: float, order: int = 2) -> tuple[sp.csr_matrix, Basis]:
    """The same stiffness through scikit-fem's generic form assembly (the benchmarks' and tests' reference)."""
    vbasis = Basis(mesh, ElementVector(scalar_element(order)), intorder=2 * (order - 1))
    lam_e, mu_e = lame_parameters(E_element, nu)

    @BilinearForm
    def elasticity(u, v, w):
        eps_u, eps_v = sym_grad(u), sym_grad(v)
        return w["lam"] * trace(eps_u) * trace(eps_v) + 2.0 * w["mu"] * ddot(eps_u, eps_v)

    nq = vbasis.dx.shape[1]
    lam_q = np.repeat(lam_e[:, None], nq, axis=1)
    mu_q = np.repeat(mu_e[:, None], nq, axis=1)
    return elasticity.assemble(vbasis, lam=lam_q, mu=mu_q).tocsr(), vbasis
