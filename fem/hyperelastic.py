"""The compressible neo-Hookean material on a vector P1/P2 basis: internal force and consistent tangent.

Each material keeps its Young's modulus and Poisson ratio through the Lamé parameters of the strain energy

    W(F) = mu/2 (I_1 - 3) - mu ln J + lambda/2 (ln J)^2,   P = mu (F - F^-T) + lambda ln J F^-T,

which linearises to the linear material of ``fem.assembly`` (the same moduli), so a small indentation gives the
linear model's answer. Total Lagrangian: gradients and weights in the reference configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import Basis

from fem.assembly import BlockPattern, lame_parameters, moduli, shape_gradients
from fem.errors import SolverError

DIM = 3


def det_cof(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Determinant and cofactor matrix ``J F^-T`` of a stack of 3 x 3 matrices given as their nine components
    (row-major), each a contiguous row of ``f`` (9, n): elementwise products of contiguous arrays, where
    LAPACK's batched ``det`` and ``inv`` pay per small matrix (their form is the reference of
    ``scripts/bench_fem.py --kernels``)."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f
    cof = np.empty_like(f)
    for out, (a, b, c, d) in zip(cof, ((f11, f22, f12, f21), (f12, f20, f10, f22), (f10, f21, f11, f20),
                                       (f21, f02, f22, f01), (f22, f00, f20, f02), (f20, f01, f21, f00),
                                       (f01, f12, f02, f11), (f02, f10, f00, f12), (f00, f11, f01, f10))):
        np.multiply(a, b, out=out)
        out -= c * d
    return f00 * cof[0] + f01 * cof[1] + f02 * cof[2], cof


@dataclass
class NeoHookean:
    """Internal force and tangent of a compressible neo-Hookean body on a vector P1/P2 basis."""

    basis: Basis
    lam: np.ndarray
    """(n_elements,) Lamé lambda of each element."""
    mu: np.ndarray

    def __post_init__(self) -> None:
        b = self.basis
        self.grads = shape_gradients(b).transpose(2, 3, 0, 1)  # (ne, nq, nloc, 3)
        ne, nq, nloc, _ = self.grads.shape
        # The gradients with the quadrature point and the direction side by side, (ne, nloc, nq * 3): F and the
        # element forces are then one batched matrix product each (scripts/bench_fem.py --kernels).
        self._grads_by_node = np.ascontiguousarray(self.grads.transpose(0, 2, 1, 3).reshape(ne, nloc, nq * DIM))
        self.dx = np.asarray(b.dx)
        self.dofs = b.element_dofs.T  # (ne, nloc)
        self.pattern = BlockPattern.of(b)
        self.scatter = self.pattern.scatter()
        self._vector_index = (DIM * self.dofs[:, :, None] + np.arange(DIM)).ravel()  # (ne * nloc * 3,) interleaved
        # The materials and weights at each quadrature point, element-major like the components of F.
        self._lam_q, self._mu_q = np.repeat(self.lam, nq), np.repeat(self.mu, nq)
        self._dx_q = self.dx.ravel()

    def components(self, u: np.ndarray) -> np.ndarray:
        """The deformation gradient's nine components (row-major ``F_iJ``), each a contiguous row over the
        quadrature points (element-major): (9, ne * nq), for ``u`` of shape (n_scalar, 3)."""
        ue = u[self.dofs]  # (ne, nloc, 3)
        ne, nq = self.grads.shape[:2]
        grad_u = (ue.transpose(0, 2, 1) @ self._grads_by_node).reshape(ne, DIM, nq, DIM)  # (e, i, q, J)
        f = grad_u.transpose(1, 3, 0, 2).reshape(DIM * DIM, ne * nq)  # a copy, contiguous by component
        f[::DIM + 1] += 1.0
        return f

    def deformation_gradient(self, u: np.ndarray) -> np.ndarray:
        """(ne, nq, 3, 3) for ``u`` of shape (n_scalar, 3)."""
        return self._stacked(self.components(u))

    def _stacked(self, c: np.ndarray) -> np.ndarray:
        """Components (9, ne * nq) as a (ne, nq, 3, 3) view."""
        ne, nq = self.grads.shape[:2]
        return c.reshape(DIM, DIM, ne, nq).transpose(2, 3, 0, 1)

    def _stress(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``P``, the cofactors ``J F^-T`` (both as components, 9 x (ne nq)), ``J`` and ``ln J`` from ``F``'s
        components ``f``."""
        J, cof = det_cof(f)
        if not (J > 0).all():  # a NaN too: an iterate gone astray is reported where it went
            ne, nq = self.grads.shape[:2]
            bad_q = ~(J > 0).reshape(ne, nq)
            bad = np.flatnonzero(bad_q.any(axis=1))
            m = self.basis.mesh
            where = m.p[:, m.t[:, bad]].mean(axis=(1, 2))
            raise SolverError(
                f"large deformation: {int(bad_q.sum())} quadrature points in {bad.size} elements inverted (det F <= 0), "
                f"around ({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}) mm in the reference configuration; the mesh "
                "cannot follow the deformation there (possibly at the rigid indentor's sharp rim, a strain singularity)"
            )
        lnJ = np.log(J)
        # P = mu (F - F^-T) + lam ln J F^-T, with F^-T = cof / J
        P = self._mu_q * f
        P += (self._lam_q * lnJ - self._mu_q) / J * cof
        return P, cof, J, lnJ

    def extremes(self, u: np.ndarray) -> dict[str, tuple[float, np.ndarray, int]]:
        """The smallest and largest principal stretch and the smallest ``J`` over the quadrature points, each as
        ``(value, reference centroid of its element in mm, element index)``: where a failing run strained most."""
        F = self.deformation_gradient(u)
        stretches = np.sqrt(np.clip(np.linalg.eigvalsh(np.einsum("eqki,eqkj->eqij", F, F)), 0.0, None))  # (ne, nq, 3)
        m = self.basis.mesh
        out = {}
        for key, values, pick in (("stretch_min", stretches.min(axis=2), np.argmin), ("stretch_max", stretches.max(axis=2), np.argmax),
                                  ("j_min", np.linalg.det(F), np.argmin)):
            e, q = np.unravel_index(pick(values), values.shape)
            out[key] = (float(values[e, q]), m.p[:, m.t[:, e]].mean(axis=1), int(e))
        return out

    def internal_force(self, u: np.ndarray) -> np.ndarray:
        """(n_scalar * 3,) interleaved."""
        P = self._stress(self.components(u))[0]
        return self._assemble(self._element_forces(P))

    def _element_forces(self, P: np.ndarray) -> np.ndarray:
        """(ne, nloc, 3): ``sum_q dx P_ij grad_j`` of each element node, for ``P``'s components (9, ne nq)."""
        ne, nq = self.grads.shape[:2]
        weighted = (P * self._dx_q).reshape(DIM, DIM, ne, nq).transpose(2, 3, 1, 0).reshape(ne, nq * DIM, DIM)
        return self._grads_by_node @ weighted

    def _assemble(self, fe: np.ndarray) -> np.ndarray:
        """Sum element vectors (ne, nloc, 3) into the interleaved global vector."""
        return np.bincount(self._vector_index, weights=fe.ravel(), minlength=DIM * self.basis.N)

    def tangent(self, u: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """The consistent tangent ``dR/du`` (CSR, interleaved) and the internal force."""
        blocks, f_int = self.tangent_blocks(u)
        return self.pattern.matrix(blocks), f_int

    def tangent_blocks(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tangent as the summed (n_blocks, 3, 3) blocks of ``self.pattern``, and the internal force."""
        P, cof, J, lnJ = self._stress(self.components(u))
        g, dx = self.grads, self.dx
        f_int = self._assemble(self._element_forces(P))
        FinvT = self._stacked(cof / J)  # (e, q, i, J)
        lnJ = lnJ.reshape(dx.shape)
        # A_iJkL = mu d_ik d_JL + (mu - lam lnJ) Finv_Li Finv_Jk + lam Finv_Ji Finv_Lk; with the spatial
        # gradients h_ai = Finv_Ji g_aJ, the block of nodes (a, b) at (i, k) is
        #   sum_q  w3 h_ai h_bk + w2 h_ak h_bi + w1 (g_a . g_b) d_ik.
        lam, mu = self.lam[:, None], self.mu[:, None]
        h = np.einsum("eqiJ,eqaJ->eqai", FinvT, g, optimize=True)
        ne, nq, nloc = g.shape[:3]
        H = h.reshape(ne, nq, nloc * DIM)
        Ht = H.transpose(0, 2, 1)
        shape = (ne, nloc, DIM, nloc, DIM)
        a = (Ht @ ((dx * lam)[..., None] * H)).reshape(shape)  # (e, a, i, b, k)
        b = (Ht @ ((dx * (mu - lam * lnJ))[..., None] * H)).reshape(shape)
        K = a.transpose(0, 1, 3, 2, 4) + b.transpose(0, 1, 3, 4, 2)  # (e, a, b, i, k): b at (a, k, b, i)
        del a, b
        wg = g * (dx * mu)[:, :, None, None]
        L = np.einsum("eqaJ,eqbJ->eab", wg, g, optimize=True)
        for i in range(DIM):
            K[:, :, :, i, i] += L
        blocks = self.scatter @ K.reshape(-1, DIM * DIM)
        return blocks.reshape(-1, DIM, DIM), f_int


def element_lame(pm, physics) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    p = physics.phantom
    lam, mu = lame_parameters(moduli(p), np.full(3, p.poisson_ratio))
    return lam[pm.material], mu[pm.material]
