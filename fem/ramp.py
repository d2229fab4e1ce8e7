"""The one load-stepping driver of an FE run, for both step solvers.

The driver owns what every run shares: meshing (and the effects' changes to the mesh), the body and its
reduction (``fem.body``), the contact zone under the indentor, the probes of the tracked target points, the
preloads applied before the indentor touches, the schedule of load (and, viscoelastic, time) steps, the events
within the ramp (``fem.physics.RampEvent``: the skin's rupture is one), the per-step records and outputs, and a
failed run's partial result. A step solver supplies the equilibrium of one step:

- ``fem.condensed.CondensedSolver``: the linear body, factorised once and condensed onto the contact DOFs, so
  that each step is a small dense contact solve;
- ``fem.newton.NewtonSolver``: finite strain (``fem.hyperelastic``), Newton's method with the contact in each
  iteration.

A step solver implements ``StepSolver``; the driver never looks at which one it runs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from skfem import Basis

from fem.body import Body, build_body
from fem.contact import ContactStep, local_frame
from fem.contact_zone import ContactZone, MultiplierMap, contact_zone
from fem.errors import SolverError
from fem.mesh import PhantomMesh, mesh_phantom
from fem.params import ModelConfig, PhantomParams
from fem.physics import Physics, RampEvent
from fem.result import FEResult, StepResult, model_version_of
from fem.skin_strain import SkinStrain

logger = logging.getLogger(__name__)

DIM = 3
TRACKED_POINTS = 8
"""Target-boundary points tracked in the image plane, as the paper's DIC tracked 8 boundary pixels."""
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


def image_frame(pm: PhantomMesh) -> np.ndarray:
    """Rows: the image plane's lateral, axial and out-of-plane directions (u, v, w)."""
    g = pm.geometry
    return np.stack([g.lateral, g.axis, g.out_of_plane])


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


@dataclass(frozen=True)
class State:
    """A solved state of the ramp: the contact, where the indentor's face stands, the iterations it took within
    its load step, and the reduced displacement (a solver that keeps it)."""

    contact: ContactStep
    face_mm: float
    iterations: int = 0
    q: np.ndarray | None = None


@dataclass(frozen=True)
class Setup:
    """What the driver built for the step solver: the run's settings and the shared pieces."""

    params: PhantomParams
    physics: Physics
    config: ModelConfig
    pm: PhantomMesh
    body: Body
    zone: ContactZone
    zmap: MultiplierMap
    probe: Any
    """(3 n_points, n_reduced) sparse: the tracked points' displacement components as a map of ``q``."""
    dt_s: float | None
    """The time step of a timed (viscoelastic) ramp; ``None`` for a quasi-static one."""
    timings: dict[str, float]


@dataclass(frozen=True)
class StepView:
    """What an effect's per-step output (``Physics.add_output``) sees of a load step."""

    pm: PhantomMesh
    basis: Basis
    physics: Physics
    displacement: np.ndarray
    """(n_scalar, 3) the displacement field, global components, the preload's included."""
    indentation_mm: float
    face_mm: float
    force_n: float


class StepSolver:
    """The interface of a step solver (see module). ``loop_timing``: the name of the ramp's time in
    ``timings_s``."""

    loop_timing = "steps"
    step_output_keys: tuple[str, ...] = ()
    """The solver's own per-step outputs (``step_outputs``)."""

    def preload(self, loads: list[np.ndarray]) -> list[np.ndarray]:
        """Apply the reduced ``loads`` in order before the indentation; the reduced displacement of each."""
        raise NotImplementedError

    def begin(self, delta: float, time_s: float | None) -> None:
        """A new load step to ``delta`` mm (at ``time_s``) starts from the last committed state."""

    def trial(self, delta: float, where: str) -> State:
        raise NotImplementedError

    def locate(self, excess: Callable[[State], float], lo: float, hi: float, trial: State, where: str) -> State:
        """The state where ``excess`` (increasing with the face position) reaches zero between ``lo`` and ``hi``."""
        raise NotImplementedError

    def carry(self, force: float, at: State, delta: float, where: str) -> State:
        """The step's state once the tissue carries ``force`` only (after an event at ``at``)."""
        raise NotImplementedError

    def commit(self, state: State, trial: bool) -> None:
        """``state`` is the step's result (``trial``: as the step's own solve found it, no event in it)."""

    def points(self, state: State) -> np.ndarray:
        """(3 n_points,) the tracked points' displacement from the preloaded state, global components."""
        raise NotImplementedError

    def field(self, state: State | None) -> np.ndarray:
        """(n_scalar, 3) the displacement field, the preload's included (``None``: the preloaded rest state)."""
        raise NotImplementedError

    def step_outputs(self, state: State) -> dict[str, float]:
        """This step's value of each of ``step_output_keys``."""
        return {}

    def final_outputs(self) -> dict[str, Any]:
        return {}

    def final_field(self, state: State) -> np.ndarray:
        """(3, n_scalar): the field a ``Solution`` keeps."""
        return self.field(state).T

    def failure_note(self, state: State | None, depth: float) -> str | None:
        return None

    def close(self) -> None:
        pass


def schedule(config: ModelConfig, physics: Physics) -> tuple[list[tuple[float, float | None]], float | None]:
    """The ramp's steps ``(indentation mm, time s or None)`` and its time step: equal indentation steps; with a
    relaxing gel, timed at the indentation speed and followed by the hold at the final indentation."""
    n = config.load_steps
    steps: list[tuple[float, float | None]] = [(config.indentation_mm * k / n, None) for k in range(1, n + 1)]
    if not physics.prony:
        return steps, None
    dt = config.indentation_mm / physics.speed_mm_s / n
    n_hold = int(round(physics.hold_s / dt))
    steps = [(d, k * dt) for k, (d, _) in enumerate(steps, 1)]
    steps += [(config.indentation_mm, (n + k) * dt) for k in range(1, n_hold + 1)]
    return steps, dt


class Events:
    """The ramp's events together: the first to happen takes over (its ``after`` force holds from then on)."""

    def __init__(self, events: tuple[tuple[str, RampEvent], ...], strain_of: Callable[[State], tuple[float, Any]] | None) -> None:
        self.events = [event for _, event in events]
        self.strain_of = strain_of
        self.happened: RampEvent | None = None

    def strain(self, state: State) -> tuple[float, Any]:
        return (0.0, None) if self.strain_of is None else self.strain_of(state)

    def excess(self, state: State, strain: float | None = None) -> float:
        if not self.events:
            return -1.0
        s = self.strain(state)[0] if strain is None else strain
        force = 0.0 if state.contact is None else state.contact.normal_force  # None: the unloaded start
        return max(event.excess(force, s) for event in self.events)

    def which(self, state: State) -> RampEvent:
        s = self.strain(state)[0]
        force = 0.0 if state.contact is None else state.contact.normal_force
        return max(self.events, key=lambda event: event.excess(force, s))


def run(params: PhantomParams, physics: Physics, config: ModelConfig, solver_of: Callable[[Setup], StepSolver],
        keep_field: bool, assembles_stiffness: bool = True) -> tuple[FEResult, PhantomMesh, Basis, np.ndarray | None]:
    """One run of ``physics`` with the step solver ``solver_of(setup)``: ``(result, mesh, basis, field)``."""
    timings: dict[str, float] = {}
    t_start = tic = time.perf_counter()
    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    for _, change in physics.mesh_changes:
        pm = change(pm, physics)
    timings["mesh"] = time.perf_counter() - tic

    tic = time.perf_counter()
    body = build_body(pm, physics, config.element_order, stiffness=assembles_stiffness)
    pm = body.pm
    zone = contact_zone(pm, body.basis, config.element_order, config.indentation_mm, physics.indentor_edge_radius_mm)
    zmap = MultiplierMap(zone.weights, local_frame(pm.geometry.axis), body.zone_dofs(zone), body.n)
    probe = body.probe_matrix(tracked_points(pm, inside=body.tie is not None))
    steps_of, dt = schedule(config, physics)
    loads = [body.reduce(load(pm, body.basis, physics)) for _, load in physics.preloads]
    timings["assembly"] = time.perf_counter() - tic

    setup = Setup(params, physics, config, pm, body, zone, zmap, probe, dt, timings)
    solver = solver_of(setup)
    frame = image_frame(pm)
    outputs: dict[str, Any] = {}
    steps: list[StepResult] = []
    iterations: list[int] = []
    last: State | None = None
    try:
        tic = time.perf_counter()
        for (effect, _), q_pre in zip(physics.preloads, solver.preload(loads)):
            d = (probe @ q_pre).reshape(-1, DIM) @ frame.T
            outputs[f"{effect}_target_displacement_mm"] = [float(c) for c in d[:TRACKED_POINTS].mean(axis=0)]
        for key in solver.step_output_keys:
            outputs[key] = []
        skin = None
        rest = 0.0
        if any(event.needs_strain for _, event in physics.events):
            skin = SkinStrain(body.basis, pm.material, large=physics.large_deformation)
            rest = skin.largest(solver.field(None))[0]
            for _, event in physics.events:
                if event.needs_strain:
                    event.check_preloaded(rest)
            outputs["skin_strain"] = []
        for effect, event in physics.events:
            if event.excess(0.0, rest) >= 0.0:
                raise ValueError(f"effect {effect!r}: its ramp event has happened before the indentor touches (excess "
                                 f"{event.excess(0.0, rest):.4g} >= 0 at rest); allowed: an event that the indentation brings on")
        events = Events(physics.events, None if skin is None else lambda s: skin.largest(solver.field(s)))
        for effect, key, _ in physics.outputs:
            if key in outputs:
                raise ValueError(f"effect {effect!r}: output {key!r} is already one of the run's outputs; choose another key")
            outputs[key] = []
        residual = math.nan
        face = 0.0
        for k, (delta, time_s) in enumerate(steps_of, 1):
            where = f"load step {k}/{len(steps_of)} ({delta:g} mm)"
            solver.begin(delta, time_s)
            fresh = events.happened is None
            if fresh:
                state = solver.trial(delta, where)
                measured = events.strain(state)
                if events.excess(state, measured[0]) > 0.0:
                    at = solver.locate(events.excess, face, delta, state, where)
                    events.happened = event = events.which(at)
                    name = next(effect for effect, e in physics.events if e is event)
                    reported = event.outputs(at.face_mm, at.contact.normal_force, events.strain(at) if event.needs_strain else None)
                    clash = sorted(set(reported) & set(outputs))
                    if clash:
                        raise ValueError(f"effect {name!r}: its event's output {clash[0]!r} is already one of the run's outputs")
                    outputs.update(reported)
                    force_at = at.contact.normal_force
                    residual = event.after(force_at)
                    if not (math.isfinite(residual) and 0.0 <= residual <= force_at):
                        raise ValueError(f"effect {name!r}: its event's after({force_at:.4g} N) gave {residual:.4g}; allowed: a "
                                         f"force between 0 and the force at the event, {force_at:.4g} N")
                    state = solver.carry(residual, at, delta, where)
                    measured = events.strain(state)
            else:
                state = solver.carry(residual, state, delta, where)
                measured = events.strain(state)
            if skin is not None:
                outputs["skin_strain"].append(measured[0])
            d = solver.points(state).reshape(-1, DIM) @ frame.T  # (n_pts, 3) in (u, v, w)
            penetration = max(0.0, delta - state.face_mm) if events.happened is not None else 0.0
            steps.append(step_record(d, state.contact, zone, delta, time_s=time_s, penetration_mm=penetration))
            for key, value in solver.step_outputs(state).items():
                outputs[key].append(value)
            if physics.outputs:
                view = StepView(pm, body.basis, physics, solver.field(state), delta, state.face_mm, state.contact.normal_force)
                for _, key, output in physics.outputs:
                    outputs[key].append(output(view))
            iterations.append(state.iterations)
            solver.commit(state, fresh and events.happened is None)
            face, last = state.face_mm, state
        timings[solver.loop_timing] = time.perf_counter() - tic
        outputs.update(solver.final_outputs())
        displacement = None
        if keep_field:
            tic = time.perf_counter()
            displacement = solver.final_field(last)
            timings["field"] = time.perf_counter() - tic
    except SolverError as exc:
        if not steps:
            raise
        exc.partial = FEResult(
            params=params, config=config, steps=tuple(steps), dofs=DIM * body.basis.N, elements=pm.mesh.t.shape[1],
            timings_s={"total": time.perf_counter() - t_start}, contact_iterations=tuple(iterations),
            model_version=model_version_of(physics.phantom), effect_outputs=outputs,
        )
        try:
            note = solver.failure_note(last, steps[-1].indentation_mm)
        except Exception as extra:  # noqa: BLE001 - the note must never hide the solver's own error
            logger.debug("no failure note (%s)", extra)
            note = None
        if note:
            exc.args = (f"{exc.args[0]}. {note}",)
        raise
    finally:
        solver.close()
    timings["total"] = time.perf_counter() - t_start
    result = FEResult(
        params=params, config=config, steps=tuple(steps), dofs=DIM * body.basis.N, elements=pm.mesh.t.shape[1],
        timings_s=timings, contact_iterations=tuple(iterations), model_version=model_version_of(physics.phantom),
        effect_outputs=outputs,
    )
    logger.info("FE run: %d DOFs, %d contact DOFs, %.2f s", DIM * body.basis.N, zmap.dofs.size, timings["total"])
    return result, pm, body.basis, displacement
