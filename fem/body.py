"""The linear body of one FE run: the stiffness with every linear effect in it, and its reduction.

``build_body`` meshes nothing; it takes the meshed phantom and the resolved ``Physics`` and returns the
reduced stiffness (support held, interface tied) together with the maps between the mesh's vector DOFs
(interleaved ``3 s + i``) and the reduced unknowns ``q``: ``u = expand(q)``, ``f_q = reduce(f)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from skfem import Basis

from fem.assembly import BlockPattern, elastic_operator, lame_parameters, moduli, scalar_basis
from fem.contact_zone import ContactZone
from fem.errors import SolverError
from fem.interface import InterfaceTie, interface_tie, split_target
from fem.linsolve import csr_keys, entry_positions
from fem.mesh import MATERIALS, PhantomMesh
from fem.physics import Physics
from fem.springs import sliding_fixed_dofs
from fem.volumetric import volumetric_stiffness

DIM = 3
GEL = MATERIALS.index("gel")


@dataclass(frozen=True)
class Body:
    pm: PhantomMesh
    basis: Basis
    K: sp.csr_matrix | None
    """Reduced stiffness (SPD); ``None`` for a body built without it (``build_body(stiffness=False)``)."""
    K_gel: sp.csr_matrix | None
    """The gel's part of ``K`` (reduced), for the viscoelastic integrator (``None`` without it)."""
    free: np.ndarray
    tie: InterfaceTie | None
    springs: sp.csr_matrix
    """The reduced stiffness terms (``Physics.stiffness_terms``: an elastic foundation, a plug-in's term; zero
    without any), which the Newton solver adds to its residual and tangent as linear springs (in ``K`` too, for
    a body built with its stiffness)."""

    @property
    def n(self) -> int:
        return self.free.size if self.tie is None else self.tie.T.shape[1]

    def reduce(self, f: np.ndarray) -> np.ndarray:
        """Full-space loads (n_full,) or (n_full, k) to the reduced unknowns."""
        ff = f[self.free]
        return ff if self.tie is None else self.tie.T.T @ ff

    def reduce_matrix(self, K: sp.csr_matrix) -> sp.csr_matrix:
        return _reduce_matrix(K, self.free, self.tie, interface_springs=False)

    def block_reduction(self, pattern: BlockPattern) -> BlockReduction:
        """The map from summed blocks on ``pattern`` (the full vector DOFs) to the reduced matrix plus the
        foundation's springs, with its sparsity fixed once (see ``BlockReduction``)."""
        if self.tie is not None:
            raise ValueError("block_reduction: a body with an interface tie mixes DOFs; use reduce_matrix")
        ids = np.arange(1, DIM * DIM * pattern.n_blocks + 1, dtype=float)  # exact in double precision
        reduced = self.reduce_matrix(pattern.matrix(ids.reshape(-1, DIM, DIM)))
        reduced.sort_indices()
        take = reduced.data.astype(np.int64) - 1
        springs = np.zeros(take.size)
        if self.springs.nnz:
            S = self.springs.tocoo()
            at = entry_positions(csr_keys(reduced.indptr, reduced.indices, self.n), S.row.astype(np.int64) * self.n + S.col)
            if at is None:
                raise ValueError("block_reduction: the foundation's springs lie outside the stiffness's pattern")
            np.add.at(springs, at, S.data)
        return BlockReduction(take, reduced.indices.copy(), reduced.indptr.copy(), self.n, springs)

    def expand(self, q: np.ndarray) -> np.ndarray:
        u = np.zeros(DIM * self.basis.N)
        u[self.free] = q if self.tie is None else self.tie.T @ q
        return u

    def index_of(self, full_dofs: np.ndarray) -> np.ndarray:
        """Reduced index of each full DOF that maps one to one (``-1`` where held or eliminated)."""
        pos = np.full(DIM * self.basis.N, -1)
        pos[self.free] = np.arange(self.free.size) if self.tie is None else self.tie.identity_index
        return pos[np.asarray(full_dofs)]

    def zone_dofs(self, zone: ContactZone) -> np.ndarray:
        """Reduced indices of the contact zone's displacement components (node-major)."""
        dofs = self.index_of((DIM * zone.dofs[:, None] + np.arange(DIM)).ravel())
        if (dofs < 0).any():
            raise SolverError("contact nodes coincide with the support: the phantom is too thin for this indentor")
        return dofs

    def probe_matrix(self, points: np.ndarray) -> sp.csr_matrix:
        """(3 n_points, n_reduced): the displacement components at ``points`` as a map of ``q``."""
        P = self.basis.probes(points).tocsr()
        full = sp.kron(P, sp.identity(DIM), format="csr")  # rows 3 p + i, columns 3 s + i
        cols = full[:, self.free]
        return (cols if self.tie is None else cols @ self.tie.T).tocsr()


@dataclass(frozen=True)
class BlockReduction:
    """Summed 3 x 3 blocks of the full vector DOFs straight to the reduced CSR matrix: one gather on a
    sparsity computed once (canonical: sorted, no duplicates), for a tangent reassembled at every Newton
    iteration."""

    take: np.ndarray
    """For each reduced entry, its index in the flattened (n_blocks, 3, 3) blocks."""
    indices: np.ndarray
    indptr: np.ndarray
    n: int
    springs: np.ndarray
    """The foundation's springs on the reduced pattern (zeros without one)."""

    def matrix(self, blocks: np.ndarray) -> sp.csr_matrix:
        data = np.asarray(blocks).reshape(-1)[self.take] + self.springs
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def _reduce_matrix(K: sp.csr_matrix, free: np.ndarray, tie: InterfaceTie | None, interface_springs: bool = True) -> sp.csr_matrix:
    Kf = K[free][:, free].tocsr()
    if tie is None:
        return Kf
    out = tie.T.T @ Kf @ tie.T
    return (out + tie.springs if interface_springs else out).tocsr()


def _checked_term(effect: str, matrix: Any, shape: tuple[int, int]) -> sp.spmatrix:
    """An effect's stiffness term, refused unless it is a finite sparse matrix of the stiffness's shape."""
    if not sp.issparse(matrix) or matrix.shape != shape:
        got = f"shape {matrix.shape}" if hasattr(matrix, "shape") else type(matrix).__name__
        raise ValueError(f"effect {effect!r}: its stiffness term gave {got}; expected a sparse matrix of shape {shape}")
    if not np.isfinite(matrix.data).all():
        raise ValueError(f"effect {effect!r}: its stiffness term has non-finite entries")
    return matrix


def build_body(pm: PhantomMesh, physics: Physics, order: int, stiffness: bool = True) -> Body:
    """Assemble and reduce the stiffness of ``pm`` with the linear effects of ``physics``; with
    ``stiffness=False`` only the basis, the support's reduction and the stiffness terms as springs (what a
    solver that assembles its own tangent needs: ``fem.newton``), ``K`` left ``None``."""
    p = physics.phantom
    if not stiffness:
        linear = {"interface_shear_stiffness": physics.interface_shear_stiffness if math.isfinite(physics.interface_shear_stiffness) else None,
                  "prony": physics.prony or None, "gel_poisson_ratio": physics.gel_poisson_ratio}
        given = {k: v for k, v in linear.items() if v is not None}
        if given:
            raise ValueError(f"build_body(stiffness=False): physics has {', '.join(f'{k}={v!r}' for k, v in given.items())}; "
                             "allowed: none of interface_shear_stiffness (finite), prony, gel_poisson_ratio, "
                             "which live in the linear stiffness (build it with stiffness=True)")
    gel_side = copy = None
    if math.isfinite(physics.interface_shear_stiffness):
        pm, gel_side, copy = split_target(pm)
    extra = None  # the stiffness terms, full space
    if not stiffness:
        basis = scalar_basis(pm.mesh, order)
        K = None
        shape = (DIM * basis.N, DIM * basis.N)
        for effect, term in physics.stiffness_terms:
            t = _checked_term(effect, term(pm, basis, physics), shape)
            extra = t.tocsr() if extra is None else (extra + t).tocsr()
    else:
        op = elastic_operator(pm.mesh, pm.material, len(MATERIALS), order)
        basis = op.basis
        E = moduli(p)
        lam0, mu0 = lame_parameters(E, np.full(3, p.poisson_ratio))
        lam, mu = lam0, mu0
        if physics.gel_poisson_ratio is not None:
            # Shear at the new ratio (same E); the bulk stiffness beyond lambda_0 acts on the element means.
            nu = np.full(3, p.poisson_ratio)
            nu[[GEL] if physics.incompressible_scope == "gel" else slice(None)] = physics.gel_poisson_ratio
            lam, mu = lame_parameters(E, nu)
        K = op.stiffness(lam0, mu)
        bulk = (lam - lam0)[pm.material]
        if bulk.any():
            elements = np.flatnonzero(bulk != 0.0)
            K = (K + volumetric_stiffness(basis, elements, bulk[elements])).tocsr()
        for effect, term in physics.stiffness_terms:
            t = _checked_term(effect, term(pm, basis, physics), K.shape)
            K = (K + t).tocsr()
            extra = t.tocsr() if extra is None else (extra + t).tocsr()
    ns = basis.N
    if physics.support_mode == "bonded":
        fixed_s = basis.get_dofs(pm.support_facets).all()
        fixed = (DIM * fixed_s[:, None] + np.arange(DIM)).ravel()
    elif physics.support_mode == "sliding":
        normal = int(np.argmax(np.abs(pm.geometry.axis)))
        fixed = sliding_fixed_dofs(basis, pm.support_facets, normal)
    elif physics.support_mode == "free":  # held by a stiffness term (an elastic foundation)
        fixed = np.zeros(0, dtype=np.int64)
    else:
        raise ValueError(f"Physics.support_mode: got {physics.support_mode!r}; allowed: bonded, sliding, free")
    free = np.setdiff1d(np.arange(DIM * ns), fixed)
    tie = None
    if gel_side is not None:
        tie = interface_tie(basis, pm, gel_side, copy, free, pm.geometry.target_center, physics.interface_shear_stiffness)
    n = free.size if tie is None else tie.T.shape[1]
    springs = sp.csr_matrix((n, n)) if extra is None else _reduce_matrix(extra, free, tie, interface_springs=False)
    K_red = None if K is None else _reduce_matrix(K, free, tie)
    K_gel = None
    if physics.prony:
        gel = (np.arange(3) == GEL).astype(float)
        K_gel_full = op.stiffness(lam0 * gel, mu * gel)
        gel_elements = np.flatnonzero(pm.material == GEL)
        if bulk[gel_elements].any():
            K_gel_full = K_gel_full + volumetric_stiffness(basis, gel_elements, bulk[gel_elements])
        K_gel = _reduce_matrix(K_gel_full.tocsr(), free, tie, interface_springs=False)
    return Body(pm, basis, K_red, K_gel, free, tie, springs)
