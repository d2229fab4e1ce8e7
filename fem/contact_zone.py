"""The candidate contact zone under the indentor face, and its mortar weights.

Non-penetration is enforced in the weak (mortar) sense: one piecewise-linear multiplier per surface vertex
``i`` of the zone, with the *weighted* gap ``g_i = sum_a W_ia g_a``, ``W_ia = int phi_i N_a ds / int phi_i ds``
(``phi_i`` the linear hat function of vertex ``i`` on the surface, ``N_a`` the displacement basis). The
contact forces on the body are ``f_a = sum_i W_ia lambda_i``. Collocating the constraint at every node
instead fails for quadratic elements: a uniform pressure has zero consistent load at a P2 triangle's
vertices, so the vertex nodes sink behind the indentor face and the force is wrong. (Wohlmuth, "Variationally
consistent discretization schemes and numerical algorithms for contact problems", Acta Numerica 2011,
doi:10.1017/S0962492911000079.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
from skfem import Basis

from fem.errors import SolverError
from fem.indentor import edge_setback
from fem.mesh import PhantomMesh

# int over a triangle of area A of phi_i (linear hat of vertex i) times a displacement basis function, / A
_P1_SAME, _P1_OTHER = 1.0 / 6.0, 1.0 / 12.0
_P2_VERTEX_SAME, _P2_VERTEX_OTHER = 1.0 / 30.0, -1.0 / 60.0
_P2_EDGE_TOUCHING, _P2_EDGE_OPPOSITE = 2.0 / 15.0, 1.0 / 15.0


@dataclass(frozen=True)
class ContactZone:
    dofs: np.ndarray
    """(n_c,) scalar DOFs of the zone's facets: where the contact forces act (the Schur set)."""
    vertices: np.ndarray
    """(n_v,) mesh vertices of the zone: one multiplier each."""
    weights: np.ndarray
    """(n_v, n_c) mortar weights ``W``; each row sums to 1."""
    gap0: np.ndarray
    """(n_v,) weighted initial gap along the indentor axis."""
    facets: np.ndarray
    vertex_areas: np.ndarray
    """(n_v,) tributary surface area of each vertex (a third of each facet around it): the contact area
    is the sum over the vertices in contact."""
    depth_offset: float = 0.0
    """How far along the axis the flat face's plane stands beyond the first-contact point when the indentation
    is zero: a rounded rim first touches later (``gap0`` counts from there); 0 for the sharp punch."""


RIM_TOLERANCE = 1e-9
"""A facet belongs to the zone when all its vertices lie within ``R (1 + RIM_TOLERANCE)`` of the axis. The
hemisphere's rim vertices lie up to 3e-6 R off r = R (gmsh's sphere-cylinder intersection), so with this
value its facets at the rim are left out (``scripts/rim_intrusion.py --rim-tolerance`` measures what taking
them in changes); the model's results are computed with this value."""


def _triangle_areas(p: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], axis=0), axis=0)


def contact_zone(pm: PhantomMesh, basis: Basis, order: int, indentation_mm: float, edge_radius_mm: float = 0.0) -> ContactZone:
    """The outer-surface facets under the indentor face that it can reach, with their mortar weights; the gap
    is along the axis to the face, rounded at the rim with ``edge_radius_mm`` (``fem.indentor``)."""
    g, mesh = pm.geometry, pm.mesh
    verts = mesh.facets[:, pm.surface_facets]  # (3, n_surface)
    x = mesh.p[:, verts].reshape(3, -1).T
    inside = (g.radial_distance(x) <= g.indentor_radius_mm * (1.0 + RIM_TOLERANCE) + 1e-9).reshape(verts.shape)

    def setback(points: np.ndarray) -> np.ndarray:
        return edge_setback(g.radial_distance(points), g.indentor_radius_mm, edge_radius_mm)

    # The indentation's zero is where the face first touches: with a rounded rim, where the skin comes nearest to
    # it, no longer the sharp rim's first point (the hemisphere's face meets its curved skin at the rim first).
    shift = float((g.initial_gap(x) + setback(x))[inside.ravel()].min(initial=np.inf)) if edge_radius_mm > 0 else 0.0
    shift = shift if np.isfinite(shift) and shift > 0 else 0.0

    def gap_of(points: np.ndarray) -> np.ndarray:
        return g.initial_gap(points) + setback(points) - shift

    gap = gap_of(x).reshape(verts.shape)
    keep = inside.all(axis=0) & (gap >= -1e-9).all(axis=0) & (gap.min(axis=0) < indentation_mm)
    if not keep.any():
        raise SolverError("no facet of the skin surface lies under the indentor face: is the mesh too coarse?")
    facets = pm.surface_facets[keep]
    fverts = verts[:, keep]
    areas = _triangle_areas(mesh.p[:, fverts])
    vertices, facet_vertices = np.unique(fverts, return_inverse=True)
    facet_vertices = facet_vertices.reshape(fverts.shape)

    rows, cols, vals = [], [], []
    corner_dofs = basis.nodal_dofs[0][fverts]  # (3, n_f)
    for i in range(3):
        for a in range(3):
            rows.append(facet_vertices[i])
            cols.append(corner_dofs[a])
            same = _P1_SAME if order == 1 else _P2_VERTEX_SAME
            other = _P1_OTHER if order == 1 else _P2_VERTEX_OTHER
            vals.append(areas * (same if i == a else other))
    if order == 2:
        edges = mesh.f2e[:, facets]  # (3, n_f)
        edge_dofs = basis.edge_dofs[0][edges]
        edge_verts = mesh.edges[:, edges]  # (2, 3, n_f)
        for i in range(3):
            touching = (edge_verts == fverts[i][None, None, :]).any(axis=0)  # (3, n_f)
            for e in range(3):
                rows.append(facet_vertices[i])
                cols.append(edge_dofs[e])
                vals.append(areas * np.where(touching[e], _P2_EDGE_TOUCHING, _P2_EDGE_OPPOSITE))
    rows, cols, vals = (np.concatenate(v) for v in (rows, cols, vals))
    dofs, col_index = np.unique(cols, return_inverse=True)
    M = np.zeros((vertices.size, dofs.size))
    np.add.at(M, (rows, col_index), vals)
    W = M / M.sum(axis=1, keepdims=True)
    gap_dofs = np.maximum(gap_of(basis.doflocs[:, dofs].T), 0.0)
    vertex_areas = np.bincount(facet_vertices.ravel(), weights=np.tile(areas / 3.0, 3), minlength=vertices.size)
    return ContactZone(dofs, vertices, W, W @ gap_dofs, facets, vertex_areas, shift)


@dataclass(frozen=True)
class MultiplierMap:
    """Between the body's reduced unknowns and the zone's multipliers in the indentor's local frame.

    ``weights`` (n_v, n_c) are the mortar weights, ``R`` the local frame's rows ``(n, t1, t2)``, ``dofs`` the
    reduced indices of the zone's ``3 n_c`` displacement components (node-major), ``n`` the reduced size.
    """

    weights: np.ndarray
    R: np.ndarray
    dofs: np.ndarray
    n: int

    def compliance(self, schur: np.ndarray) -> np.ndarray:
        """``C_hat = W R S^-1 R^T W^T`` (3 n_v, 3 n_v), symmetric, from the stiffness condensed onto ``dofs``
        (``S`` symmetric; indefinite only for a finite-strain tangent past a loss of stability)."""
        nc, W, R = self.dofs.size // 3, self.weights, self.R
        try:
            c4 = la.solve(schur, np.eye(3 * nc), assume_a="sym").reshape(nc, 3, nc, 3)
        except la.LinAlgError as exc:
            raise SolverError(f"the stiffness condensed onto the contact zone is singular: {exc}") from exc
        c = np.einsum("ia,pm,ambn,qn,jb->ipjq", W, R, c4, R, W, optimize=True).reshape(3 * W.shape[0], -1)
        return 0.5 * (c + c.T)

    def load(self, force: np.ndarray) -> np.ndarray:
        """Reduced load vector of the local multiplier forces ``force`` (n_v, 3)."""
        out = np.zeros(self.n)
        out[self.dofs] = self.dof_load(force)
        return out

    def dof_load(self, force: np.ndarray) -> np.ndarray:
        """The load of ``force`` on ``dofs`` only (in their order)."""
        return (self.weights.T @ force @ self.R).ravel()

    def displacement(self, q: np.ndarray) -> np.ndarray:
        """(n_v, 3) local, multiplier-weighted displacement of the zone in the reduced field ``q``."""
        return self.dof_displacement(q[self.dofs])

    def dof_displacement(self, values: np.ndarray) -> np.ndarray:
        """(n_v, 3) local zone displacement from the values of ``dofs`` alone."""
        return self.weights @ (np.asarray(values).reshape(-1, 3) @ self.R.T)


class RimIntrusion:
    """How far the outer surface outside the contact zone has passed into the indentor. The zone holds the
    facets that lie wholly under the face at rest (exact for small displacements), so neither skin drawn in
    under the face from beside the rim nor the nodes under the face of facets that the zone leaves out at the
    rim (the production hemisphere's rim vertices lie up to 3e-6 R off r = R, beyond the zone's tolerance)
    are held by it, and the indentor has no side wall. For each surface node outside the zone that lies within
    the indentor's radius and above its face, the smaller of its distance inside the side wall and its height
    above the face; ``depth`` is the largest (0 when none intrudes). Reported per load step as
    ``rim_intrusion_mm``: the model's own measure of where its contact stops being valid."""

    def __init__(self, pm, basis, zone, edge_radius_mm: float = 0.0) -> None:  # noqa: ANN001
        surface = np.unique(basis.get_dofs(pm.surface_facets).all())
        self.outside = np.setdiff1d(surface, zone.dofs)
        self.x0 = basis.doflocs[:, self.outside].T
        self.g = pm.geometry
        self.edge_radius_mm = edge_radius_mm
        self.depth_offset = zone.depth_offset

    def depths(self, u: np.ndarray, face_at: float) -> np.ndarray:
        """Each outside node's intrusion (negative: outside the indentor) for the displacement field ``u``
        (n_scalar, 3), the indentation ``face_at`` mm counted from where the face first touches (the sharp rim's
        first-contact point, or later for a rounded rim: ``zone.depth_offset``)."""
        x = self.x0 + np.asarray(u)[self.outside]
        r, R = self.g.radial_distance(x), self.g.indentor_radius_mm
        face = face_at + self.depth_offset - edge_setback(r, R, self.edge_radius_mm)  # the face's surface at r
        return np.minimum(R - r, face - self.g.initial_gap(x))

    def depth(self, u: np.ndarray, face_at: float) -> float:
        """The largest intrusion (0 when no node intrudes)."""
        return float(max(self.depths(u, face_at).max(initial=0.0), 0.0))
