"""The linear step solver: the body factorised once and condensed onto the contact zone.

The body is linear elastic and held by its support, so everything away from the indentor is linear: the
stiffness is factorised once, condensed exactly onto the candidate contact DOFs (a Schur complement), and
the tracked target points' displacements are precomputed as a linear map of the contact forces. Each load step
of the ramp (``fem.ramp``) is then a small dense contact solve (``fem.contact``); the full field is recovered
only where it is asked for (a strain, an output, the last step). A relaxing gel (``fem.prony``) adds a constant
stiffness and a history load per step, which enters the contact solve as a displacement offset. A preload
superposes (linear), and the contact geometry stays the reference one.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy.optimize import brentq

from fem.contact import ContactProblem, ContactStep
from fem.contact_zone import MultiplierMap
from fem.errors import SolverError
from fem.linsolve import factorize
from fem.prony import PronyIntegrator
from fem.ramp import DIM, Setup, State, StepSolver


class History:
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


class CondensedSolver(StepSolver):
    """Each load step a dense contact solve on the condensed compliance (see module)."""

    loop_timing = "contact"

    def __init__(self, setup: Setup) -> None:
        self.setup = s = setup
        body, zmap = s.body, s.zmap
        tic = time.perf_counter()
        K = body.K
        integrator = None
        if s.physics.prony:
            integrator = PronyIntegrator(body.K_gel, s.physics.prony, s.dt_s)
            K = (K + integrator.extra_stiffness).tocsr()
        self.factor = factor = factorize(K, zmap.dofs, s.config.solver)
        try:
            c_hat = zmap.compliance(factor.schur)
            s.timings["factorization"] = time.perf_counter() - tic
            tic = time.perf_counter()
            x = factor.solve(s.probe.T.toarray())
            # Point displacements (global) = T_local @ f_local for local contact forces f_local.
            nc, nv = s.zone.dofs.size, s.zone.vertices.size
            T = x[zmap.dofs].T  # (3 n_pts, 3 nc) in global force components
            n_pts = s.probe.shape[0] // DIM
            T_hat = np.einsum("pbn,qn,jb->pjq", T.reshape(DIM * n_pts, nc, DIM), zmap.R, s.zone.weights, optimize=True)
            self.T_hat = T_hat.reshape(DIM * n_pts, DIM * nv)
            s.timings["tracking"] = time.perf_counter() - tic
            self.problem = ContactProblem(c_hat, s.zone.gap0, s.physics.friction)
            self.history = History(integrator, factor, zmap, s.probe) if integrator is not None else None
        except BaseException:
            factor.close()
            raise
        self.preload_field = np.zeros(body.n)
        self.previous: ContactStep | None = None
        self.last_delta = 0.0
        self.offset, self.point_offset = None, 0.0

    def preload(self, loads: list[np.ndarray]) -> list[np.ndarray]:
        out = [self.factor.solve(load) for load in loads]
        for u in out:
            self.preload_field = self.preload_field + u
        return out

    def begin(self, delta: float, time_s: float | None) -> None:
        self.delta = delta
        self.offset, self.point_offset = self.history.offset() if self.history is not None else (None, 0.0)

    def _solve(self, delta: float, guess: np.ndarray | None = None) -> ContactStep:
        return self.problem.solve_step(delta, self.previous, guess, self.offset)

    def trial(self, delta: float, where: str) -> State:
        p = self.previous
        guess = None if p is None or self.last_delta == 0 else p.force * (delta / self.last_delta)
        state = self._solve(delta, guess)
        return State(state, delta, state.iterations)

    def _where(self, excess, lo: float, hi: float, what: str, where: str) -> float:  # noqa: ANN001
        """The indentation in ``[lo, hi]`` at which ``excess`` of the state solved there, increasing with the
        indentation, reaches zero (``lo`` if it is there already)."""

        def at(d: float) -> float:
            c = self._solve(d)
            return excess(State(c, d, c.iterations))

        if at(lo) >= 0.0:
            return lo
        try:
            return brentq(at, lo, hi, xtol=1e-9)
        except (ValueError, RuntimeError) as exc:
            raise SolverError(f"{what} at {where}: not found between {lo:.6g} and {hi:.6g} mm ({exc})") from exc

    def locate(self, excess, lo: float, hi: float, trial: State, where: str) -> State:  # noqa: ANN001
        at = self._where(excess, lo, hi, "the event", where)
        c = self._solve(at)
        return State(c, at, c.iterations)

    def carry(self, force: float, at: State, delta: float, where: str) -> State:
        """The step at which the tissue carries ``force``: the face's position is found, not imposed."""
        face = self._where(lambda s: s.contact.normal_force - force, 0.0, delta, f"the face position carrying {force:.4g} N", where)
        c = dataclasses.replace(self._solve(face), face_position=face)
        return State(c, face, c.iterations)

    def commit(self, state: State, trial: bool) -> None:
        if self.history is not None:
            self.history.advance(state.contact.force)
        self.previous, self.last_delta = state.contact, self.delta

    def points(self, state: State) -> np.ndarray:
        return self.T_hat @ state.contact.force.ravel() + self.point_offset

    def _reduced(self, state: State | None, preload: bool) -> np.ndarray:
        if state is None:
            return self.preload_field.copy()
        q = self.factor.solve(self.setup.zmap.load(state.contact.force))
        if preload:
            q = q + self.preload_field
        if self.history is not None:
            q = q + self.history.last_offset_field
        return q

    def field(self, state: State | None) -> np.ndarray:
        return self.setup.body.expand(self._reduced(state, preload=True)).reshape(-1, DIM)

    def final_field(self, state: State) -> np.ndarray:
        """The indentation's field, without the preload's (which superposes)."""
        return self.setup.body.expand(self._reduced(state, preload=False)).reshape(-1, DIM).T

    def close(self) -> None:
        self.factor.close()
