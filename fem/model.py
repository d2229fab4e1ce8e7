"""One FE run: mesh, assemble, condense onto the contact zone, ramp the indentation, track the target.

The body is linear elastic and held by its support, so everything away from the indentor is linear: the
stiffness is factorised once, condensed exactly onto the candidate contact DOFs (a Schur complement), and
the tracked target points' displacements are precomputed as a linear map of the contact forces. Each of the
``load_steps`` quasi-static steps is then a small dense contact solve (``fem.contact``); the full field is
recovered once, at the last step, when asked for.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from skfem import Basis

from fem.body import build_body
from fem.contact import ContactProblem, ContactStep, local_frame
from fem.contact_zone import ContactZone, MultiplierMap, contact_zone
from fem.effects import Physics, resolve_physics
from fem.effects.gravity import body_force_vector
from fem.effects.rupture import SkinStrain, check_unloaded_strain, rupture_excess, rupture_outputs
from fem.effects.viscoelastic import PronyIntegrator
from fem.linsolve import factorize
from fem.mesh import PhantomMesh, mesh_phantom
from fem.params import ModelConfig, PhantomParams
from fem.result import FEResult, StepResult, model_version_of
from fem.threads import fe_threads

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


INSIDE_FRACTION = 0.95
"""With the target split from the gel (``interface_slip``), its boundary points are tracked at this fraction
of its radius, inside the faceted target, so that they move with the target and not with the gel."""


def tracked_points(pm: PhantomMesh, inside: bool = False) -> np.ndarray:
    """(3, 9): the target's boundary points on its image-plane equator, then its centre."""
    g = pm.geometry
    angles = 2.0 * np.pi * np.arange(TRACKED_POINTS) / TRACKED_POINTS
    radius = g.target_radius_mm * (INSIDE_FRACTION if inside else 1.0)
    rim = g.target_center[:, None] + radius * (
        np.outer(g.lateral, np.cos(angles)) + np.outer(g.axis, np.sin(angles))
    )
    return np.column_stack([rim, g.target_center])


def solve(params: PhantomParams, config: ModelConfig | None = None, *, keep_field: bool = True) -> Solution:
    """Run the FE model of ``params`` under ``config``; raise ``FEError`` if meshing or solving fails. OpenBLAS is
    held to one thread meanwhile (``fem.threads``)."""
    with fe_threads():
        return _solve(params, config, keep_field)


def _solve(params: PhantomParams, config: ModelConfig | None, keep_field: bool) -> Solution:
    config = config or ModelConfig()
    physics = resolve_physics(params, config)
    if physics.large_deformation:
        from fem.effects.large_deformation import solve_large_deformation

        return solve_large_deformation(params, physics, config, keep_field=keep_field)
    timings: dict[str, float] = {}
    t_start = tic = time.perf_counter()

    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    timings["mesh"] = time.perf_counter() - tic

    tic = time.perf_counter()
    body = build_body(pm, physics, config.element_order)
    pm, basis = body.pm, body.basis
    ns = basis.N
    zone = contact_zone(pm, basis, config.element_order, config.indentation_mm, physics.indentor_edge_radius_mm)
    nodes = zone.dofs
    contact_dofs = body.zone_dofs(zone)
    integrator = None
    K = body.K
    if physics.prony:
        dt = config.indentation_mm / physics.speed_mm_s / config.load_steps
        integrator = PronyIntegrator(body.K_gel, physics.prony, dt)
        K = (K + integrator.extra_stiffness).tocsr()
    timings["assembly"] = time.perf_counter() - tic

    tic = time.perf_counter()
    factor = factorize(K, contact_dofs, config.solver)
    try:
        nc, nv = nodes.size, zone.vertices.size
        R = local_frame(pm.geometry.axis)
        zmap = MultiplierMap(zone.weights, R, contact_dofs, body.n)
        c_hat = zmap.compliance(factor.schur)
        timings["factorization"] = time.perf_counter() - tic

        tic = time.perf_counter()
        points = tracked_points(pm, inside=body.tie is not None)
        probe = body.probe_matrix(points)  # (3 n_pts, n_reduced)
        x = factor.solve(probe.T.toarray())
        # Point displacements (global) = T_local @ f_local for local contact forces f_local.
        T = x[contact_dofs].T  # (3 n_pts, 3 nc) in global force components
        n_pts = points.shape[1]
        T_hat = np.einsum("pbn,qn,jb->pjq", T.reshape(DIM * n_pts, nc, DIM), R, zone.weights, optimize=True)
        T_hat = T_hat.reshape(DIM * n_pts, DIM * nv)
        timings["tracking"] = time.perf_counter() - tic

        tic = time.perf_counter()
        outputs: dict[str, float | list[float]] = {}
        if physics.body_force is not None:
            # Linear: the preload superposes and the contact geometry is the reference one (fem.effects.gravity).
            u_g = factor.solve(body.reduce(body_force_vector(basis, physics.body_force)))
            d = (probe @ u_g).reshape(-1, DIM) @ _image_frame(pm).T
            outputs["gravity_target_displacement_mm"] = [float(c) for c in d[:TRACKED_POINTS].mean(axis=0)]
        problem = ContactProblem(c_hat, zone.gap0, physics.friction)
        history = _History(integrator, factor, zmap, probe) if integrator is not None else None
        strain_of = None
        if math.isfinite(physics.rupture_strain_threshold):
            skin = SkinStrain(basis, pm.material)
            preload = np.zeros(body.n) if physics.body_force is None else u_g
            check_unloaded_strain(physics, skin.largest(body.expand(preload).reshape(ns, DIM))[0])

            def strain_of(state: ContactStep) -> tuple[float, np.ndarray]:  # the field recovered: one more substitution
                q = factor.solve(zmap.load(state.force)) + preload
                if history is not None:
                    q = q + history.last_offset_field
                return skin.largest(body.expand(q).reshape(ns, DIM))

        steps, iterations, last, extra = _ramp(problem, config, physics, T_hat, pm, zone, history, strain_of)
        outputs.update(extra)
        timings["contact"] = time.perf_counter() - tic

        displacement = None
        if keep_field:
            tic = time.perf_counter()
            q = factor.solve(zmap.load(last.force))
            if history is not None:
                q = q + history.last_offset_field
            displacement = body.expand(q).reshape(ns, DIM).T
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
        model_version=model_version_of(physics.phantom),
        effect_outputs=outputs,
    )
    logger.info("FE run: %d DOFs, %d contact DOFs, %.2f s", DIM * ns, DIM * nodes.size, timings["total"])
    return Solution(result, pm, basis, displacement)


def _image_frame(pm: PhantomMesh) -> np.ndarray:
    g = pm.geometry
    return np.stack([g.lateral, g.axis, g.out_of_plane])  # rows: u, v, w


class _History:
    """The viscoelastic history load of each step, as the contact solve's offset and the points' share."""

    def __init__(self, integrator: PronyIntegrator, factor, zmap: MultiplierMap, probe) -> None:  # noqa: ANN001
        self.integrator, self.factor, self.zmap, self.probe = integrator, factor, zmap, probe
        self.last_offset_field = np.zeros(zmap.n)

    def offset(self) -> tuple[np.ndarray, np.ndarray]:
        """``(contact offset (n_v, 3) local, point displacements (3 n_pts,))`` of the coming step's history."""
        x = self.factor.solve(-self.integrator.history_force())
        self.last_offset_field = x
        return self.zmap.displacement(x), self.probe @ x

    def advance(self, force: np.ndarray) -> None:
        self.integrator.advance(self.factor.solve(self.zmap.load(force)) + self.last_offset_field)


def _ramp(problem: ContactProblem, config: ModelConfig, physics: Physics, T_hat: np.ndarray, pm: PhantomMesh,
          zone: ContactZone, history: _History | None, strain_of=None):  # noqa: ANN001, ANN202
    """The quasi-static (or, viscoelastic, timed) steps, with the skin's rupture when it is on (``strain_of``: the
    skin's largest principal strain in a contact state and where it is, when its threshold is on)."""
    frame = _image_frame(pm)
    n = config.load_steps
    schedule = [(config.indentation_mm * k / n, None) for k in range(1, n + 1)]
    if history is not None:
        dt = config.indentation_mm / physics.speed_mm_s / n
        n_hold = int(round(physics.hold_s / dt))
        schedule = [(d, k * dt) for k, (d, _) in enumerate(schedule, 1)]
        schedule += [(config.indentation_mm, (n + k) * dt) for k in range(1, n_hold + 1)]
    steps: list[StepResult] = []
    iterations: list[int] = []
    outputs: dict[str, float | list[float]] = {}
    if strain_of is not None:
        outputs["skin_strain"] = []

    def strain(state: ContactStep) -> tuple[float, np.ndarray | None]:
        return (0.0, None) if strain_of is None else strain_of(state)

    def excess(state: ContactStep) -> float:
        return rupture_excess(physics, state.normal_force, strain(state)[0])

    residual = math.nan
    previous: ContactStep | None = None
    last_delta = 0.0
    ruptured = False
    for delta, time_s in schedule:
        offset, point_offset = history.offset() if history is not None else (None, 0.0)
        guess = None if previous is None or last_delta == 0 else previous.force * (delta / last_delta)
        if not ruptured:
            state = problem.solve_step(delta, previous, guess, offset)
            measured = strain(state)
            if rupture_excess(physics, state.normal_force, measured[0]) > 0.0:
                at = _indentation_where(problem, previous, offset, excess, 0.0 if previous is None else last_delta, delta)
                punctured = problem.solve_step(at, previous, None, offset)
                outputs.update(rupture_outputs(at, punctured.normal_force, strain(punctured) if strain_of else None))
                residual = physics.rupture_residual_fraction * punctured.normal_force
                ruptured = True
        if ruptured:
            state = _force_controlled(problem, previous, offset, residual, delta)
            measured = strain(state)
        if strain_of is not None:
            outputs["skin_strain"].append(measured[0])
        d = (T_hat @ state.force.ravel() + point_offset).reshape(-1, DIM) @ frame.T  # (n_pts, 3) in (u, v, w)
        penetration = max(0.0, delta - state.face_position) if ruptured else 0.0
        steps.append(step_record(d, state, zone, delta, time_s=time_s, penetration_mm=penetration))
        iterations.append(state.iterations)
        if history is not None:
            history.advance(state.force)
        previous, last_delta = state, delta
    return steps, iterations, previous, outputs


def step_record(d: np.ndarray, state: ContactStep, zone: ContactZone, delta: float, **extra: float | None) -> StepResult:
    """The step's record from the tracked points' displacements ``d`` (n_pts, 3) in the image frame (u, v, w)."""
    rim, centre = d[:TRACKED_POINTS], d[TRACKED_POINTS]
    return StepResult(
        indentation_mm=delta,
        force_n=state.normal_force,
        target_motion_mm=float(np.mean(np.hypot(rim[:, 0], rim[:, 1]))),
        target_motion_3d_mm=float(np.mean(np.linalg.norm(rim, axis=1))),
        target_displacement_mm=tuple(rim.mean(axis=0)),
        centroid_motion_mm=float(np.linalg.norm(centre)),
        centroid_displacement_mm=tuple(centre),
        contact_nodes=int(state.active.sum()),
        contact_area_mm2=float(zone.vertex_areas[state.active].sum()),
        stick_nodes=int(state.stick.sum()),
        **extra,
    )


def _indentation_where(problem: ContactProblem, previous: ContactStep | None, offset, excess, lo: float, hi: float) -> float:  # noqa: ANN001
    """The indentation in ``[lo, hi]`` at which ``excess`` of the contact state, increasing with the indentation,
    reaches zero (``lo`` if it is there already)."""

    def at(d: float) -> float:
        return excess(problem.solve_step(d, previous, None, offset))

    if at(lo) >= 0.0:
        return lo
    return brentq(at, lo, hi, xtol=1e-9)


def _force_controlled(problem: ContactProblem, previous: ContactStep | None, offset, force: float, delta: float) -> ContactStep:  # noqa: ANN001
    """The step at which the tissue carries ``force``: the face's position is found, not imposed."""
    at = _indentation_where(problem, previous, offset, lambda state: state.normal_force - force, 0.0, delta)
    state = problem.solve_step(at, previous, None, offset)
    return dataclasses.replace(state, face_position=at)


def simulate(params: PhantomParams, config: ModelConfig | None = None) -> FEResult:
    """The FE result of ``params`` under ``config`` (no field kept)."""
    return solve(params, config, keep_field=False).result
