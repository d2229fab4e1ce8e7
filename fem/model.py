"""One FE run: mesh, assemble, condense onto the contact zone, ramp the indentation, track the target.

The body is linear elastic and held by its support, so everything away from the indentor is linear: the
stiffness is factorised once, condensed exactly onto the candidate contact DOFs (a Schur complement), and
the tracked target points' displacements are precomputed as a linear map of the contact forces. Each of the
``load_steps`` quasi-static steps is then a small dense contact solve (``fem.contact``); the full field is
recovered once, at the last step, when asked for.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as la
from skfem import Basis

from fem.assembly import elastic_operator, lame_parameters
from fem.contact import ContactProblem, ContactStep, local_frame
from fem.contact_zone import ContactZone, contact_zone
from fem.errors import SolverError
from fem.linsolve import factorize
from fem.mesh import PhantomMesh, mesh_phantom
from fem.params import ModelConfig, PhantomParams
from fem.result import FEResult, StepResult, model_version_of

logger = logging.getLogger(__name__)

DIM = 3
TRACKED_POINTS = 8
"""Target-boundary points tracked in the image plane, as the paper's DIC tracked 8 boundary pixels."""


@dataclass(frozen=True)
class Solution:
    """An FE result together with the mesh and the final displacement field (for figures)."""

    result: FEResult
    mesh: PhantomMesh
    basis: Basis
    displacement: np.ndarray | None
    """(3, n_scalar_dofs) displacement at the last load step, global components; ``None`` if not kept."""


def tracked_points(pm: PhantomMesh) -> np.ndarray:
    """(3, 9): the target's boundary points on its image-plane equator, then its centre."""
    g = pm.geometry
    angles = 2.0 * np.pi * np.arange(TRACKED_POINTS) / TRACKED_POINTS
    rim = g.target_center[:, None] + g.target_radius_mm * (
        np.outer(g.lateral, np.cos(angles)) + np.outer(g.axis, np.sin(angles))
    )
    return np.column_stack([rim, g.target_center])


def solve(params: PhantomParams, config: ModelConfig | None = None, *, keep_field: bool = True) -> Solution:
    """Run the FE model of ``params`` under ``config``; raise ``FEError`` if meshing or solving fails."""
    config = config or ModelConfig()
    if config.effects:
        raise NotImplementedError("physical effects are validated but not yet simulated by this model version")
    timings: dict[str, float] = {}
    t_start = tic = time.perf_counter()

    pm = mesh_phantom(params, config.mesh_refinement)
    timings["mesh"] = time.perf_counter() - tic

    tic = time.perf_counter()
    op = elastic_operator(pm.mesh, pm.material, 3, config.element_order)
    E = np.array([params.skin_modulus_mpa, 1e-3 * params.gel_modulus_kpa, params.target_modulus_mpa])
    K = op.stiffness(*lame_parameters(E, params.poisson_ratio))
    basis = op.basis
    ns = basis.N
    fixed_s = basis.get_dofs(pm.support_facets).all()
    fixed = (DIM * fixed_s[:, None] + np.arange(DIM)).ravel()
    free = np.setdiff1d(np.arange(DIM * ns), fixed)
    free_index = np.full(DIM * ns, -1)
    free_index[free] = np.arange(free.size)
    K_free = K[free][:, free].tocsr()
    zone = contact_zone(pm, basis, config.element_order, config.indentation_mm)
    nodes = zone.dofs
    contact_dofs = free_index[(DIM * nodes[:, None] + np.arange(DIM)).ravel()]
    if (contact_dofs < 0).any():
        raise SolverError("contact nodes coincide with the support: the phantom is too thin for this indentor")
    timings["assembly"] = time.perf_counter() - tic

    tic = time.perf_counter()
    factor = factorize(K_free, contact_dofs, config.solver)
    try:
        nc = nodes.size
        R = local_frame(pm.geometry.axis)
        compliance = la.cho_solve(la.cho_factor(factor.schur), np.eye(DIM * nc))
        c4 = compliance.reshape(nc, DIM, nc, DIM)
        # Rotate to the local frame (n, t1, t2), then map onto the multipliers: C_hat = W C W^T.
        c_hat = np.einsum("ia,pm,ambn,qn,jb->ipjq", zone.weights, R, c4, R, zone.weights, optimize=True)
        nv = zone.vertices.size
        c_hat = c_hat.reshape(DIM * nv, DIM * nv)
        c_hat = 0.5 * (c_hat + c_hat.T)
        timings["factorization"] = time.perf_counter() - tic

        tic = time.perf_counter()
        points = tracked_points(pm)
        probes = basis.probes(points).tocsr()  # (n_points, n_scalar)
        n_pts = points.shape[1]
        rhs = np.zeros((free.size, DIM * n_pts))
        pr = probes.tocoo()
        for i in range(DIM):
            rows = free_index[DIM * pr.col + i]
            ok = rows >= 0
            rhs[rows[ok], DIM * pr.row[ok] + i] += pr.data[ok]
        x = factor.solve(rhs)
        # Point displacements (global) = T_local @ f_local for local contact forces f_local.
        T = x[contact_dofs].T  # (3 n_pts, 3 nc) in global force components
        T_hat = np.einsum("pbn,qn,jb->pjq", T.reshape(DIM * n_pts, nc, DIM), R, zone.weights, optimize=True)
        T_hat = T_hat.reshape(DIM * n_pts, DIM * nv)
        timings["tracking"] = time.perf_counter() - tic

        tic = time.perf_counter()
        friction = math.inf if config.friction == "bonded" else float(config.friction)
        problem = ContactProblem(c_hat, zone.gap0, friction)
        steps, iterations, last = _ramp(problem, config, T_hat, pm, zone)
        timings["contact"] = time.perf_counter() - tic

        displacement = None
        if keep_field:
            tic = time.perf_counter()
            f_global = (zone.weights.T @ last.force @ R).ravel()
            load = np.zeros(free.size)
            load[contact_dofs] = f_global
            u = np.zeros(DIM * ns)
            u[free] = factor.solve(load)
            displacement = u.reshape(ns, DIM).T
            timings["field"] = time.perf_counter() - tic
    finally:
        factor.close()
    timings["total"] = time.perf_counter() - t_start
    result = FEResult(
        params=params,
        config=config,
        steps=tuple(steps),
        dofs=DIM * ns,
        elements=pm.mesh.t.shape[1],
        timings_s=timings,
        contact_iterations=tuple(iterations),
        model_version=model_version_of(params),
    )
    logger.info("FE run: %d DOFs, %d contact DOFs, %.2f s", DIM * ns, DIM * nodes.size, timings["total"])
    return Solution(result, pm, basis, displacement)


def _ramp(problem: ContactProblem, config: ModelConfig, T_hat: np.ndarray, pm: PhantomMesh, zone: ContactZone):  # noqa: ANN202
    g = pm.geometry
    frame = np.stack([g.lateral, g.axis, g.out_of_plane])  # image frame rows: u, v, w

    steps: list[StepResult] = []
    iterations: list[int] = []
    previous: ContactStep | None = None
    last_delta = 0.0
    for k in range(1, config.load_steps + 1):
        delta = config.indentation_mm * k / config.load_steps
        guess = None if previous is None else previous.force * (delta / last_delta)
        state = problem.solve_step(delta, previous, guess)
        d = (T_hat @ state.force.ravel()).reshape(-1, DIM) @ frame.T  # (n_pts, 3) in (u, v, w)
        rim, centre = d[:TRACKED_POINTS], d[TRACKED_POINTS]
        area = float(zone.vertex_areas[state.active].sum())
        steps.append(
            StepResult(
                indentation_mm=delta,
                force_n=state.normal_force,
                target_motion_mm=float(np.mean(np.hypot(rim[:, 0], rim[:, 1]))),
                target_motion_3d_mm=float(np.mean(np.linalg.norm(rim, axis=1))),
                target_displacement_mm=tuple(rim.mean(axis=0)),
                centroid_motion_mm=float(np.linalg.norm(centre)),
                centroid_displacement_mm=tuple(centre),
                contact_nodes=int(state.active.sum()),
                contact_area_mm2=area,
                stick_nodes=int(state.stick.sum()),
            )
        )
        iterations.append(state.iterations)
        previous, last_delta = state, delta
    return steps, iterations, previous


def simulate(params: PhantomParams, config: ModelConfig | None = None) -> FEResult:
    """The FE result of ``params`` under ``config`` (no field kept)."""
    return solve(params, config, keep_field=False).result
