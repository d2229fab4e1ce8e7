"""The target split from the gel: the interface's tie and its shear springs (``Physics.interface_shear_stiffness``).

The mesh is split along the target's surface (the target elements get their own copies of the interface
nodes, and so of the P2 edge DOFs). Across the split the normal displacement stays continuous (no gap, no
overlap: a bilateral, frictionless contact, exact by elimination: the target side's normal component is the
gel side's) and the tangential jump ``[u_t]`` is resisted by a shear stiffness ``k`` (N/mm per mm^2):
energy ``k/2 int |[u_t]|^2 ds``. The normal at a node is the target sphere's radial direction, which lets the
target spin freely in its cavity when ``k = 0``, so ``k`` must stay positive.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import Basis, BilinearForm, FacetBasis, MeshTet

from fem.mesh import MATERIALS, PhantomMesh

TARGET = MATERIALS.index("target")



def _locate(entities: np.ndarray, wanted: np.ndarray, n: int) -> np.ndarray:
    """Column index in ``entities`` (k, m) of each column of ``wanted`` (k, w), as unordered vertex sets of a
    mesh with ``n`` vertices (edges k = 2, facets k = 3)."""

    def keys(cols: np.ndarray) -> np.ndarray:
        out = np.zeros(cols.shape[1], dtype=np.int64)
        for row in np.sort(cols, axis=0).astype(np.int64):
            out = out * n + row
        return out

    have = keys(entities)
    order = np.argsort(have)
    return order[np.searchsorted(have[order], keys(wanted))]


def split_target(pm: PhantomMesh) -> tuple[PhantomMesh, np.ndarray, np.ndarray]:
    """The phantom mesh with the target elements on their own copies of the interface vertices.

    Returns ``(split mesh, interface facets of the gel side, copy)``: ``copy[v]`` is the target-side vertex of
    interface vertex ``v`` (``-1`` elsewhere).
    """
    mesh, mat = pm.mesh, pm.material
    f2t = mesh.f2t
    both = (f2t[1] >= 0)
    a = np.where(both, mat[f2t[0]], -1)
    b = np.where(both, mat[np.maximum(f2t[1], 0)], -1)
    interface = np.flatnonzero(both & ((a == TARGET) != (b == TARGET)))
    verts = np.unique(mesh.facets[:, interface])
    nv = mesh.nvertices
    copy = np.full(nv, -1, dtype=np.int64)
    copy[verts] = nv + np.arange(verts.size)
    t = mesh.t.copy()
    target_el = mat == TARGET
    sub = t[:, target_el]
    moved = copy[sub] >= 0
    sub[moved] = copy[sub][moved]
    t[:, target_el] = sub
    p = np.hstack([mesh.p, mesh.p[:, verts]])
    new = MeshTet(p, t)
    # The outer surface and the support are far from the target: find their facets in the new numbering.

    def renumber(facets: np.ndarray) -> np.ndarray:
        return _locate(new.facets, mesh.facets[:, facets], p.shape[1])

    gel_side = renumber(interface)
    split = dataclasses.replace(pm, mesh=new, surface_facets=renumber(pm.surface_facets), support_facets=renumber(pm.support_facets))
    return split, gel_side, copy


@dataclass(frozen=True)
class InterfaceTie:
    """``u_free = T q`` on the split mesh's free DOFs, and the interface's shear springs in ``q``."""

    T: sp.csr_matrix
    springs: sp.csr_matrix
    identity_index: np.ndarray
    """For each free DOF, its index in ``q`` when it maps one to one (every DOF off the target's side of the
    interface), else ``-1``."""


def interface_tie(basis: Basis, split: PhantomMesh, gel_side: np.ndarray, copy: np.ndarray, free: np.ndarray,
                  centre: np.ndarray, stiffness: float) -> InterfaceTie:
    """The elimination of the target side's normal components and the tangential springs (see module)."""
    mesh = split.mesh
    ns = basis.N
    # Pairs of scalar DOFs (gel side, target side): vertices, then P2 edge midpoints.
    gel_v = np.flatnonzero(copy >= 0)
    pairs = [np.column_stack([basis.nodal_dofs[0][gel_v], basis.nodal_dofs[0][copy[gel_v]]])]
    if basis.edge_dofs.size:
        edges = np.unique(mesh.f2e[:, gel_side])
        ev = mesh.edges[:, edges]
        target_edges = _locate(mesh.edges, copy[ev], mesh.nvertices)
        pairs.append(np.column_stack([basis.edge_dofs[0][edges], basis.edge_dofs[0][target_edges]]))
    pairs = np.vstack(pairs)
    x = basis.doflocs[:, pairs[:, 0]].T
    n = x - centre
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)

    free_pos = np.full(3 * ns, -1)
    free_pos[free] = np.arange(free.size)
    eliminated = (3 * pairs[:, 1][:, None] + np.arange(3)).ravel()
    if (free_pos[eliminated] < 0).any() or (free_pos[(3 * pairs[:, 0][:, None] + np.arange(3)).ravel()] < 0).any():
        raise ValueError("interface_slip: the target touches a held boundary; it must lie inside the gel")
    keep = np.ones(free.size, dtype=bool)
    keep[free_pos[eliminated]] = False
    identity_index = np.full(free.size, -1)
    identity_index[keep] = np.arange(keep.sum())
    m = int(keep.sum())
    npair = pairs.shape[0]
    b_index = m + np.arange(2 * npair).reshape(npair, 2)  # the target side's two tangential unknowns
    rows, cols, vals = [np.flatnonzero(keep)], [identity_index[keep]], [np.ones(m)]
    gel_q = identity_index[free_pos[(3 * pairs[:, 0][:, None] + np.arange(3))]]  # (npair, 3)
    tgt_rows = free_pos[(3 * pairs[:, 1][:, None] + np.arange(3))]  # (npair, 3)
    # u_target = n n^T u_gel + t1 b1 + t2 b2
    for c in range(3):
        for d in range(3):
            rows.append(tgt_rows[:, c]); cols.append(gel_q[:, d]); vals.append(n[:, c] * n[:, d])
        rows.append(tgt_rows[:, c]); cols.append(b_index[:, 0]); vals.append(t1[:, c])
        rows.append(tgt_rows[:, c]); cols.append(b_index[:, 1]); vals.append(t2[:, c])
    nq = m + 2 * npair
    T = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(free.size, nq))

    # Tangential jump (3 components per pair) as a map from q: j = t1 (b1 - t1.u) + t2 (b2 - t2.u).
    jr, jc, jv = [], [], []
    for c in range(3):
        for tk, bk in ((t1, 0), (t2, 1)):
            jr.append(3 * np.arange(npair) + c); jc.append(b_index[:, bk]); jv.append(tk[:, c])
            for d in range(3):
                jr.append(3 * np.arange(npair) + c); jc.append(gel_q[:, d]); jv.append(-tk[:, c] * tk[:, d])
    J = sp.csr_matrix((np.concatenate(jv), (np.concatenate(jr), np.concatenate(jc))), shape=(3 * npair, nq))
    # Consistent interface mass on the gel side's DOFs, restricted to the pairs.
    fb = FacetBasis(mesh, basis.elem, facets=gel_side, intorder=4)

    @BilinearForm
    def mass(u, v, w):  # noqa: ANN001, ANN202
        return u * v

    M = mass.assemble(fb).tocsr()[pairs[:, 0]][:, pairs[:, 0]]
    springs = stiffness * (J.T @ sp.kron(M, sp.identity(3)) @ J)
    return InterfaceTie(T, springs.tocsr(), identity_index)
