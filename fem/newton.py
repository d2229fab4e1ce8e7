"""Finite strain: Newton's method per load step with the contact in every iteration (the ramp's second step
solver, ``fem.ramp``), on the neo-Hookean material of ``fem.hyperelastic``.

Every load step of the ramp is solved by Newton's method with the contact in it: the tangent is
factorised and condensed onto the contact DOFs (as the linear model does once), the out-of-balance force
becomes a displacement offset of the contact solve, and the contact forces and the displacement increment
come out together. The indentor's flat face stays normal to its axis, so the gap along the axis is exact in
the deformed configuration; the candidate nodes are those under the face in the reference one. Each load
step starts from the last step's increment extrapolated (``PREDICTOR``; the converged state where that inverts
an element, or after a step that had to be cut; a predicted step that fails is cut like any other, its halves
started from the converged state). A tangent is kept across iterations and load steps, its iteration accelerated
by Anderson mixing (``fem.anderson``: the kept tangent drifts mostly beside the rim, a few modes that the mixing
removes; the mixing's differences carry over from one load step to the next until the tangent is refactorised,
so a step's first iterate is already extrapolated); it is refactorised (in place, the ordering kept) when an
iteration reduces the residual by less than ``REFACTOR_RATIO`` (not counting a step's first, which meets the new
indentation), and factorised as symmetric indefinite where it has lost definiteness. A step that fails
(``MAX_ITERATIONS``, a stall of ``STALL_ITERATIONS`` iterations without progress, a contact solve that does not
converge, an inverted element) is cut in two from the last converged state, its halves solved by full Newton (a
fresh tangent at the start, another whenever the residual falls by less than ``NEWTON_RATIO``), up to
``MAX_CUTS`` times deep; past that a ``SolverError`` names the step, the residual history and a hint, never a
hang, and the ramp attaches the converged steps (``partial``).

A preload is applied in its own ramp of ``PRELOAD_STEPS`` before the indentor touches, which is then placed
against the preloaded skin. After an event within the ramp (the skin's rupture), the face is drawn back in
steps of the ramp's size until the tissue carries the event's force, which Brent's method finds within the last
of them (``NewtonSolver.carry``); the steps after it hold the released state (no rate effect).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import brentq

from fem.anderson import Anderson
from fem.contact import ContactProblem
from fem.contact_zone import RimIntrusion
from fem.errors import SolverError
from fem.hyperelastic import NeoHookean, element_lame
from fem.linsolve import factorize
from fem.mesh import MATERIALS, PhantomMesh, element_quality
from fem.ramp import DIM, Setup, State, StepSolver

logger = logging.getLogger(__name__)

PRELOAD_STEPS = 5
"""Load steps of a preload's own ramp."""
TOLERANCE = 1e-5
"""Newton converges when the out-of-balance force is below this fraction of the load scale (the largest nodal
force over the largest load, the contact's or the body's). On the coarse cube with the rounded rim the motion
and force it leaves agree with a solve a thousand times tighter to 2e-5 at every step to 6 mm
(``tests/test_effects.py::test_newton_tolerance_moves_motion_and_force_by_less_than_2e5``), well below the
production mesh's discretisation error of about 5e-4; Abaqus's default force criterion is 5e-3 of the average
force. (Until 2026-12 it was 1e-6.)"""

PREDICTOR = True
"""Start each load step's Newton iteration from the linear extrapolation of the last two converged states; not
after a step that had to be cut, whose increment went through a sudden change (on the production cube with the
sharp rim, the skin's snap under the rim at 4.8-5.1 mm) and is no path to extrapolate: the step after it then
converges in 7 iterations instead of 12 (from its predicted start the residual was 6.0, 60 times a usual step's; at
``REFACTOR_RATIO`` 0.7, where that step was cut)."""

CONTACT_ACCEPT = 1e-5
"""A contact solve inside a Newton iteration that cycles short of its own tolerance (``fem.contact.TOLERANCE``,
1e-10) is accepted when its best iterate's residual is below this (relative to the stiffness scale times the
indentation: gaps and slips right to 1e-5 of the indentation, 60 nm at 6 mm, against the mesh's discretisation
error of about 5e-4); the cycles come from the condensed tangent turning indefinite past a loss of stability."""

MAX_ITERATIONS = 60

STALL_ITERATIONS = 8
"""A step fails when this many iterations in a row do not lower the residual below its best before them."""

MAX_CUTS = 4
"""A failed load step is halved at most this many times (down to 1/16 of it)."""

REFACTOR_RATIO = 0.9
"""Refactorise the tangent when one iteration reduces the residual by less than this factor. With the sharp rim a
step's second iteration often reduces it by 0.5-0.6 only, where the contact set changes, and the kept tangent
with Anderson mixing then converges in one or two more iterations (about 50 ms each) without the refactorisation
(about 0.8 s, 1 s with the tangent's assembly). With the mixing's differences carried from step to step (``Newton.mixing``), production cube, 20 steps to
6 mm, sharp rim: 9 factorisations, 161 iterations and no step cut at 0.9, against 16, 143 and 1 cut at 0.8 and 20,
146 and 1 cut at 0.7 (the cut step to 5.1 mm, where the skin under the rim snaps, alone took 10 of those 20); 9 and
161 at 0.95 and 1; with the 0.25-mm rim 5 factorisations and 131 iterations at 0.7-0.9, 4 and 149 at 0.95 (one-off
runs, motion and force within 2e-6 of each other). Before the mixing was carried over: 20 factorisations and 156
iterations at 0.7 (9c78bf0) against 30 and 121 at 0.5 (44ae618)."""

NEWTON_RATIO = 0.2
"""In a retried step, refactorise when one iteration reduces the residual by less than this factor."""

ANDERSON_DEPTH = 5
"""Iterates over which the kept tangent's iteration is extrapolated (``fem.anderson``), the last load step's
included while the tangent is the same (``Newton.mixing``): on the production cube with the rounded rim that
takes 131 iterations against 154 with the mixing started afresh at each step, the factorisations as before (5);
10 deep takes 128 and 4, but 24 factorisations against 20 with the sharp rim (both at ``REFACTOR_RATIO`` 0.7)."""

TIME_PARTS = ("tangents", "factorizations", "substitutions", "contact", "residuals")
"""The parts of the Newton solve's time that a run reports (``timings_s["newton_<part>"]``): the tangents' assembly,
their factorisations (with the zone's compliance), the forward and back substitutions, the contact solves between
them, and the residuals (the internal force)."""

QUALITY_PERCENTILE = 5
"""A failure's note calls the most crushed element distorted at rest when its mean-ratio quality lies below this
percentile of its material's elements (a mesh defect, not the deformation's doing)."""

XTOL_MM = 1e-5
"""Brent's tolerance on the face position of an event and of the release: with the production cube's stiffness,
about 0.1 N/mm, the force found is within 1e-6 N, below what the Newton tolerance leaves (the linear model's,
whose trials are cheap, is 1e-9 mm)."""


RIM_BAND = (0.7, 1.3)
"""Distances from the indentor's axis, in indentor radii, that count as beside its rim."""



def strain_note(material: NeoHookean, u: np.ndarray, pm: PhantomMesh, depth: float, edge_radius_mm: float = 0.0) -> str:
    """Where the last converged state strained most, for a failure's message, with each place's distance from the
    indentor's axis in indentor radii, and whether the element where ``J`` is least was distorted at rest (its
    mean-ratio quality against its material's: ``QUALITY_PERCENTILE``); when the largest stretch lies beside the rim,
    the hint that goes with it."""
    g = pm.geometry
    x = material.extremes(u)

    def radii(c: np.ndarray) -> float:
        return float(g.radial_distance(c[None, :])[0]) / g.indentor_radius_mm

    def where(key: str) -> str:
        _, c, e = x[key]
        return f"({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) mm, {MATERIALS[int(pm.material[e])]}, {radii(c):.2f} R from the indentor's axis"

    # Whether the most crushed element was a distorted one at rest (a mesh defect) or one that the deformation
    # crushed: the strain localising in the skin, which a finer mesh resolves sooner (README, Status).
    e_j = x["j_min"][2]
    quality = element_quality(pm.mesh)
    same = quality[pm.material == pm.material[e_j]]
    median = float(np.median(same))
    shape = ("well shaped at rest" if quality[e_j] >= median else
             "distorted at rest" if quality[e_j] < np.percentile(same, QUALITY_PERCENTILE) else "of ordinary shape at rest")
    text = (f"At the last converged step ({depth:g} mm) the principal stretches span {x['stretch_min'][0]:.2f} (at "
            f"{where('stretch_min')}) to {x['stretch_max'][0]:.2f} (at {where('stretch_max')}); J down to {x['j_min'][0]:.2f} "
            f"(at {where('j_min')}, in an element {shape}: mean-ratio quality {quality[e_j]:.2f}, the "
            f"{MATERIALS[int(pm.material[e_j])]}'s median {median:.2f})")
    if RIM_BAND[0] <= radii(x["stretch_max"][1]) <= RIM_BAND[1] and x["stretch_max"][0] > 1.5:
        edge = ("its sharp edge concentrates strain: a rounded edge (effect indentor_edge) may carry the run further"
                if edge_radius_mm <= 0.0 else
                f"its edge (rounded, radius {edge_radius_mm:g} mm) concentrates strain: a larger radius may carry the run further")
        text += (f". The largest stretch lies beside the indentor's rim, where {edge}; a finer mesh need not (it resolves "
                 "the strain there: on the production hemisphere it stalled sooner), and a real skin may tear there (effect "
                 "rupture, which combines with large deformation)")
    return text


def stalled(history: list[float]) -> bool:
    """``STALL_ITERATIONS`` iterations in a row that bring the residual no lower than its best before them
    (the first entry, the state the step starts from, is not a best: the new indentation raises it)."""
    n = STALL_ITERATIONS
    return len(history) > n + 1 and min(history[-n:]) >= min(history[1:-n])


class Newton:
    """Newton's method on the reduced unknowns, with the contact solved on each condensed tangent."""

    def __init__(self, body, material: NeoHookean, zmap, solver: str) -> None:  # noqa: ANN001
        self.body, self.material, self.zmap, self.solver = body, material, zmap, solver
        self.reduction = body.block_reduction(material.pattern)  # the same sparsity for every tangent
        self.factor = None
        self.C_hat = None
        self.factorizations = 0
        self.indefinite_tangents = 0
        self.cuts = 0
        self.contact_accepts = 0
        """Contact solves taken at their best iterate short of their tolerance (``CONTACT_ACCEPT``)."""
        self.predictor_rejections = 0
        """Load steps whose predicted start inverted an element, started from the converged state instead."""
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        """The last state and its residual (reduced internal force plus springs), read-only: a load step starts
        where the previous one converged."""
        self.substitutions = 0
        """Forward and back substitutions made: one per iteration that does not end its step."""
        self.seconds = dict.fromkeys(TIME_PARTS, 0.0)
        """Where the time went (``TIME_PARTS``)."""
        self.mixing = Anderson(ANDERSON_DEPTH)
        """The kept tangent's mixing: its differences carry over from one load step to the next and are forgotten
        at each factorisation (they belong to the tangent they were made with) and before an unmixed update (the
        zone moved off the state its contact forces were solved on)."""

    def close(self) -> None:
        if self.factor is not None:
            self.factor.close()
            self.factor = None

    def _residual_tangent(self, q: np.ndarray, tangent: bool):  # noqa: ANN202
        if not tangent and self._last is not None and np.array_equal(self._last[0], q):
            return self._last[1], None
        tic = time.perf_counter()
        u = self.body.expand(q).reshape(-1, DIM)
        if tangent:
            blocks, f_int = self.material.tangent_blocks(u)
            out = self.body.reduce(f_int) + self.body.springs @ q, self.reduction.matrix(blocks)
            self.seconds["tangents"] += time.perf_counter() - tic
            return out
        r = self.body.reduce(self.material.internal_force(u)) + self.body.springs @ q
        r.flags.writeable = False  # shared with the cache
        self._last = (q.copy(), r)
        self.seconds["residuals"] += time.perf_counter() - tic
        return r, None

    def _refactor(self, K: sp.csr_matrix) -> None:
        """Factorise the tangent: Cholesky while it is positive definite, else symmetric indefinite LDL^T; a
        PARDISO factor is refactorised in place (its ordering and symbolic analysis reused)."""
        tic = time.perf_counter()
        self.mixing.reset()
        try:
            self._factorize(K)
        finally:
            self.seconds["factorizations"] += time.perf_counter() - tic

    def _factorize(self, K: sp.csr_matrix) -> None:
        factor = None
        if self.factor is not None and hasattr(self.factor, "refactor"):
            try:
                factor = self.factor if self.factor.refactor(K) else None
            except SolverError:  # no longer positive definite: the old factor is gone
                self.close()
                factor = factorize(K, self.zmap.dofs, self.solver, definite=False)
        if factor is None:
            try:
                factor = factorize(K, self.zmap.dofs, self.solver)
            except SolverError:
                # Past a loss of stability of the free body (the compressed skin under the face, which the contact
                # holds): the tangent is still the exact linearisation, factorised as indefinite (PARDISO perturbs
                # tiny pivots, so the solve is slightly inexact: the residual is the true one and decides
                # convergence); the contact solve decides whether the constrained state is in equilibrium.
                factor = factorize(K, self.zmap.dofs, self.solver, definite=False)
        logger.debug("large deformation: tangent factorised %s", "in place" if factor is self.factor else "anew")
        if factor is not self.factor:
            self.close()
            self.factor = factor
        if getattr(factor, "negative_eigenvalues", 0) > 0:  # PARDISO's inertia (SuperLU does not report it)
            self.indefinite_tangents += 1
        self.C_hat = self.zmap.compliance(factor.schur)
        self.factorizations += 1

    def advance(self, q, f_ext, problem_of, start, delta, previous, where, w_ref, cuts=0, guess=None):  # noqa: ANN001, ANN201
        """Equilibrium at ``delta`` from the converged state ``q`` at ``start``, its Newton iteration started from
        ``guess`` when given (``step``); a step whose Newton solve fails is cut in two (from the same converged
        state, with a fresh tangent and no guess), at most ``MAX_CUTS`` times."""
        try:
            return self.step(q, f_ext, problem_of, delta, previous, where, w_ref, fresh=cuts > 0, guess=guess)
        except SolverError as exc:
            if cuts >= MAX_CUTS:
                raise SolverError(f"{exc} (after {cuts} step cut{'s' * (cuts != 1)}, to a step of {delta - start:.3g} mm)") from exc
            self.cuts += 1
            logger.debug("large deformation: %s failed (%s); cutting it at %.4g mm", where, exc, 0.5 * (start + delta))
        mid = 0.5 * (start + delta)
        q, contact, its = self.advance(q, f_ext, problem_of, start, mid, previous, f"{where}, substep to {mid:.4g} mm", w_ref, cuts + 1)
        q, contact, more = self.advance(q, f_ext, problem_of, mid, delta, contact, where, w_ref, cuts + 1)
        return q, contact, its + more

    def step(self, q, f_ext, problem_of, delta, previous, where, w_ref=None, fresh=False, guess=None):  # noqa: ANN001, ANN201
        """Equilibrium at ``delta`` (contact if ``problem_of`` is given): ``(q, contact step, iterations)``.

        ``guess``: where the iteration starts instead of ``q`` (a predictor), unless an element is inverted there.

        Raises ``SolverError`` after ``MAX_ITERATIONS``, or sooner when ``STALL_ITERATIONS`` iterations in a
        row bring the residual no lower than before them (a stalled or cycling solve)."""
        history: list[float] = []
        contact = previous
        force = np.zeros((self.zmap.weights.shape[0], DIM)) if previous is None else previous.force
        if guess is not None:
            try:
                self._residual_tangent(guess, tangent=False)
                q = guess
            except SolverError:  # the predictor inverted an element: start from the converged state
                self.predictor_rejections += 1
        # A retried (cut) step is solved by full Newton from a fresh tangent, the robust path; the rest by the
        # kept tangent with Anderson mixing, which refactorises only when the mixed iteration slows down.
        if fresh:
            mixing = Anderson(0)
        else:
            mixing = self.mixing
            mixing.new_step()  # the map changed by the new indentation only
        ratio, first = (NEWTON_RATIO, 1) if fresh else (REFACTOR_RATIO, 2)
        drift = 0.0  # the last mixing's move of the zone away from the state its contact forces were solved on
        converged = False
        for it in range(1, MAX_ITERATIONS + 1):
            r_int, _ = self._residual_tangent(q, tangent=False)
            load_c = self.zmap.load(force) if problem_of is not None else 0.0
            out_of_balance = f_ext + load_c - r_int
            scale = max(float(np.abs(f_ext).max()), float(np.abs(load_c).max()) if problem_of is not None else 0.0, 1e-12)
            history.append(float(np.abs(out_of_balance).max()) / scale)
            if it > 1 and history[-1] < TOLERANCE:
                if drift <= TOLERANCE * max(abs(delta), 1.0):
                    converged = True
                    break
                # In balance, but the mixing moved the zone off the state its contact forces were solved on:
                # one unmixed update (the history forgotten) brings them together, no new tangent needed.
                mixing.reset()
            elif stalled(history):
                break
            # The first solve of a step meets the new indentation: its rise is the load's, not slowness.
            slow = len(history) > first and history[-1] > ratio * history[-2] and history[-1] >= TOLERANCE
            if self.factor is None or slow or it == 1 and (previous is None or fresh):
                try:
                    self._refactor(self._residual_tangent(q, tangent=True)[1])
                except SolverError as exc:
                    raise SolverError(
                        f"large deformation: the tangent at {where}, Newton iteration {it}, cannot be factorised "
                        f"({exc}); residual history {', '.join(f'{h:.1e}' for h in history)}. Hint: the body may "
                        "have lost stability (a buckling skin); more load steps, or a smaller indentation"
                    ) from exc
            if problem_of is not None:
                # The contact solved on the condensed tangent inside one solve: the rest of the load moves the zone
                # by x_s, which is the contact problem's offset; its forces are added before the back substitution.
                problem, q_zone = problem_of(self.C_hat), q[self.zmap.dofs]

                def zone_load(x_s: np.ndarray, problem=problem, q_zone=q_zone, forces=force) -> np.ndarray:  # noqa: ANN001
                    nonlocal contact
                    tic_contact = time.perf_counter()
                    try:
                        offset = self.zmap.dof_displacement(q_zone + x_s) - (0.0 if w_ref is None else w_ref)
                        contact = problem.solve_step(delta, previous, forces, offset, accept=CONTACT_ACCEPT)
                        self.contact_accepts += math.isfinite(contact.accepted)
                        return self.zmap.dof_load(contact.force)
                    finally:
                        self.seconds["contact"] += time.perf_counter() - tic_contact

            self.substitutions += 1
            tic, contact_before = time.perf_counter(), self.seconds["contact"]
            try:
                if problem_of is None:
                    q_next = q + self.factor.solve(f_ext - r_int)
                else:
                    q_next = q + self.factor.solve_condensed(f_ext - r_int, zone_load)
            finally:  # the contact's own time, inside the substitution, counted apart
                self.seconds["substitutions"] += time.perf_counter() - tic - (self.seconds["contact"] - contact_before)
            q = mixing(q, q_next)
            if problem_of is None:
                continue
            drift = float(np.abs(q[self.zmap.dofs] - q_next[self.zmap.dofs]).max())
            force = contact.force
        if not converged:
            how = "stalled" if stalled(history) else "did not converge"
            raise SolverError(
                f"large deformation: Newton {how} at {where} in {len(history)} iterations; "
                f"residual history {', '.join(f'{h:.1e}' for h in history[-10:])}. "
                "Hint: more load steps (ModelConfig.load_steps) make each step smaller; a very soft gel under a "
                "stiff skin may need a smaller indentation."
            )
        logger.debug("large deformation: %s converged in %d iterations (%d factorisations so far): %s", where, it,
                     self.factorizations, " ".join(f"{h:.1e}" for h in history))
        if problem_of is not None:
            contact = dataclasses.replace(contact, iterations=it)
        return q, contact, it


class NewtonSolver(StepSolver):
    """Each load step a Newton solve with the contact in it (see module)."""

    loop_timing = "newton"
    step_output_keys = ("rim_intrusion_mm",)

    def __init__(self, setup: Setup) -> None:
        self.setup = s = setup
        tic = time.perf_counter()
        body = s.body
        self.material = NeoHookean(body.basis, *element_lame(s.pm, s.physics))
        self.newton = Newton(body, self.material, s.zmap, s.config.solver)
        s.timings["assembly"] += time.perf_counter() - tic
        self.q = np.zeros(body.n)
        self.q_pre = self.q
        self.f_ext = np.zeros(body.n)
        self.gap0 = s.zone.gap0
        self.face_shift = 0.0
        self.w_ref = s.zmap.displacement(self.q)
        self.intrusion = RimIntrusion(s.pm, body.basis, s.zone, s.physics.indentor_edge_radius_mm)
        self.previous = None
        self.before: np.ndarray | None = None  # the converged state a step before ``q``
        self.face = 0.0
        self.released: State | None = None
        self.step_iterations = 0
        self.total_iterations = 0

    def problem(self, C: np.ndarray) -> ContactProblem:
        return ContactProblem(C, self.gap0, self.setup.physics.friction)

    def preload(self, loads: list[np.ndarray]) -> list[np.ndarray]:
        out = []
        zmap = self.setup.zmap
        for load in loads:
            start, base = self.q, self.f_ext
            for k in range(1, PRELOAD_STEPS + 1):
                self.q, _, _ = self.newton.step(self.q, base + load * k / PRELOAD_STEPS, None, 0.0, None,
                                                f"preload step {k}/{PRELOAD_STEPS}")
            self.f_ext = base + load
            out.append(self.q - start)
        if loads:
            gap0 = self.gap0 + zmap.displacement(self.q)[:, 0]
            self.face_shift = float(gap0.min())
            self.gap0 = gap0 - self.face_shift  # the indentor is placed against the preloaded skin
        self.q_pre = self.q.copy()
        self.w_ref = zmap.displacement(self.q_pre)
        return out

    def begin(self, delta: float, time_s: float | None) -> None:
        self.step_iterations = 0

    def _advance(self, q, start, delta, previous, where):  # noqa: ANN001, ANN202
        q, contact, its = self.newton.advance(q, self.f_ext, self.problem, start, delta, previous, where, self.w_ref)
        self.step_iterations += its
        return q, contact

    def trial(self, delta: float, where: str) -> State:
        # Predictor: the last step's increment again (equal steps), as Abaqus/Standard extrapolates by default.
        guess = None if self.before is None or not PREDICTOR else 2.0 * self.q - self.before
        self.cuts_before = self.newton.cuts
        q, contact, its = self.newton.advance(self.q, self.f_ext, self.problem, self.face, delta, self.previous, where,
                                              self.w_ref, guess=guess)
        self.step_iterations += its
        return State(contact, delta, self.step_iterations, q)

    def _where(self, q, contact, face, excess, lo, hi, what, sought, known, where):  # noqa: ANN001, ANN202
        """``(q, contact step, face)`` where ``excess(q, contact)``, increasing with the face position, reaches zero
        (``sought``, for the error), the face between ``lo`` and ``hi``, solved from the converged state ``(q,
        contact)`` at ``face`` (``contact`` None: the unloaded start, no force); ``known``: states already solved, by
        face position."""
        solved = dict(known)
        solved[face] = (q, contact)

        def at(d: float) -> float:
            if d not in solved:
                solved[d] = self._advance(q, face, d, contact, f"{where}, {what} at {d:.6g} mm")
            return excess(*solved[d])

        if at(lo) >= 0.0:
            found = lo
        else:
            try:
                found = brentq(at, lo, hi, xtol=XTOL_MM)
            except (ValueError, RuntimeError) as exc:
                raise SolverError(f"large deformation: {what} at {where}: {sought} not found between {lo:.6g} "
                                  f"and {hi:.6g} mm ({exc})") from exc
        at(found)  # brentq returns a point it evaluated: a cache hit, kept in case it ever does not
        return (*solved[found], found)

    def locate(self, excess, lo: float, hi: float, trial: State, where: str) -> State:  # noqa: ANN001
        q, contact, at = self._where(self.q, self.previous, self.face, lambda q_d, c_d: excess(State(c_d, math.nan, 0, q_d)),
                                     lo, hi, "the event", "the face position where the event happens", {hi: (trial.q, trial.contact)},
                                     where)
        return State(contact, at, self.step_iterations, q)

    def carry(self, force: float, at: State, delta: float, where: str) -> State:
        """The released state: from the event at ``at`` the face is drawn back in steps of the ramp's size until
        the tissue carries ``force``, found by Brent's method within the last of them; every later step holds it
        (past the event the tissue carries the force at the same face position, in the same state)."""
        if self.released is not None:
            return dataclasses.replace(self.released, iterations=0)
        q, contact, hi = at.q, at.contact, at.face_mm
        step = delta - self.face
        if force < contact.normal_force:
            while contact.normal_force > force:
                lo = max(hi - step, 0.0)
                q_lo, c_lo = self._advance(q, hi, lo, contact, f"{where}, the release to {lo:.6g} mm")
                if c_lo.normal_force <= force:
                    q, contact, hi = self._where(q, contact, hi, lambda q_d, c_d: c_d.normal_force - force, lo, hi, "the release",
                                                 f"the force after the event, {force:.4g} N,", {lo: (q_lo, c_lo)}, where)
                    break
                if lo == 0.0:
                    raise SolverError(f"large deformation: the release at {where}: the face drawn back to 0 mm still "
                                      f"carries {c_lo.normal_force:.4g} N, above the force after the event, {force:.4g} N")
                q, contact, hi = q_lo, c_lo, lo
        self.released = State(contact, hi, 0, q)
        return State(contact, hi, self.step_iterations, q)

    def commit(self, state: State, trial: bool) -> None:
        if trial:
            self.before = self.q if self.newton.cuts == self.cuts_before else None
        self.q, self.previous, self.face = state.q, state.contact, state.face_mm
        self.total_iterations += state.iterations

    def points(self, state: State) -> np.ndarray:
        return self.setup.probe @ (state.q - self.q_pre)

    def field(self, state: State | None) -> np.ndarray:
        return self.setup.body.expand(self.q_pre if state is None else state.q).reshape(-1, DIM)

    def step_outputs(self, state: State) -> dict[str, float]:
        return {"rim_intrusion_mm": self.intrusion.depth(self.field(state), state.face_mm + self.face_shift)}

    def final_outputs(self) -> dict:
        n = self.newton
        self.setup.timings.update({f"newton_{part}": seconds for part, seconds in n.seconds.items()})
        return {"newton_iterations": int(self.total_iterations), "tangent_factorizations": n.factorizations,
                "indefinite_tangents": n.indefinite_tangents, "step_cuts": n.cuts, "substitutions": n.substitutions,
                "contact_accepts": n.contact_accepts, "predictor_rejections": n.predictor_rejections}

    def failure_note(self, state: State | None, depth: float) -> str | None:
        return strain_note(self.material, self.setup.body.expand(self.q).reshape(-1, DIM), self.setup.pm, depth,
                           self.setup.physics.indentor_edge_radius_mm)

    def close(self) -> None:
        self.newton.close()
