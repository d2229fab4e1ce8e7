"""Unilateral frictional contact between a rigid flat-ended indentor and the skin, on the condensed system.

The indentor is an analytic rigid body: a flat face normal to its axis ``a``, of radius ``R``, advancing by
``delta`` along ``a`` (a rounded rim, ``fem.effects.indentor_edge``, enters only through the initial gaps). Candidate nodes are the outer-surface nodes within ``R`` of the axis; node ``j``
starts ``g0_j`` behind the face's first-contact plane. With ``w = C f`` the nodes' displacement under the
contact forces ``f`` (``C`` the compliance condensed onto the candidates, exact for the linear body), each
load step solves, in the local frame (normal ``n = a``, tangents ``t1, t2``):

- non-penetration: ``g_j = g0_j + w_nj - delta >= 0``, ``p_j >= 0``, ``p_j g_j = 0``;
- Coulomb friction on the slip increment ``s_j = w_tj - w_tj(previous step)``: ``|f_tj| <= mu p_j``, with
  ``s_j = 0`` while ``|f_tj| < mu p_j`` (stick) and ``f_tj = -mu p_j s_j/|s_j|`` when slipping;
  ``mu = 0`` is frictionless and ``mu = inf`` bonded (no slip once in contact: a node that arrives during a
  step is anchored where it stands at the end of it).

These are written as Alart-Curnier's augmented-Lagrangian equations and solved by a semi-smooth (generalised)
Newton method (Alart & Curnier 1991, doi:10.1016/0045-7825(91)90022-X), dense because the condensed
system has only a few hundred unknowns. The contact zone, the stick zone and the pressures come out of the
solve; nothing about them is assumed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from fem.errors import SolverError

logger = logging.getLogger(__name__)

MAX_ITERATIONS = 60
TOLERANCE = 1e-10
"""Convergence: the residual's largest entry relative to the load scale ``r * delta``."""


def local_frame(axis: np.ndarray) -> np.ndarray:
    """Rows ``(n, t1, t2)``: the indentor axis and two tangents, right-handed."""
    n = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return np.stack([n, t1, np.cross(n, t1)])


@dataclass(frozen=True)
class ContactStep:
    """The converged state of one load step: local forces and displacements at the candidate nodes."""

    force: np.ndarray
    """(n_c, 3) contact force on the body, local ``(p, f_t1, f_t2)``."""
    displacement: np.ndarray
    """(n_c, 3) node displacement, local ``(w_n, w_t1, w_t2)``."""
    active: np.ndarray
    stick: np.ndarray
    iterations: int
    face_position: float = math.nan
    """Where the indentor face stands when the step was solved at a given force instead (rupture)."""
    accepted: float = math.nan
    """The residual of a solve that stopped short of ``TOLERANCE`` and was accepted (``solve_step(accept=)``);
    NaN for a converged one."""

    @property
    def normal_force(self) -> float:
        return float(self.force[:, 0].sum())


class ContactProblem:
    """The condensed contact problem of one run: compliance, initial gaps and the friction law."""

    def __init__(self, compliance: np.ndarray, gap0: np.ndarray, friction: float) -> None:
        n = gap0.size
        if compliance.shape != (3 * n, 3 * n):
            raise ValueError(f"compliance: expected shape {(3 * n, 3 * n)}, got {compliance.shape}")
        if friction < 0:
            raise ValueError(f"friction: got {friction!r}; allowed: >= 0 (inf for bonded)")
        self.C = compliance
        self.gap0 = np.asarray(gap0, dtype=float)
        self.mu = float(friction)
        # Augmentation parameter: the stiffness scale of the condensed system, so p and r*g compare.
        self.r = 1.0 / float(np.mean(np.diag(compliance)[0::3]))
        self.n = n

    def solve_step(
        self, delta: float, previous: ContactStep | None, guess: np.ndarray | None = None, offset: np.ndarray | None = None,
        accept: float | None = None,
    ) -> ContactStep:
        """Contact forces at indentation ``delta`` given the previous converged step (for the slip).

        ``offset`` (n_c, 3), local: displacement of the nodes that does not come from the contact forces
        (a viscoelastic history, a Newton iterate's out-of-balance load), so that ``w = C f + offset``.
        ``accept``: when the semi-smooth Newton does not reach ``TOLERANCE`` in ``MAX_ITERATIONS`` (it can cycle
        between two sets when ``C`` is indefinite, a finite-strain tangent past a loss of stability), its best iterate
        is returned if its residual is below ``accept`` (same measure), marked with that residual (``accepted``)
        and the iterations spent; without it, or above it, a ``SolverError``.
        """
        if accept is not None and not TOLERANCE < accept < 1.0:
            raise ValueError(f"accept: got {accept!r}; allowed: None or a number in ({TOLERANCE:g}, 1), the residual "
                             "(relative to the stiffness scale times the indentation) at which a solve that cycles is taken")
        n, C, r = self.n, self.C, self.r
        w0 = np.zeros(3 * n) if offset is None else np.asarray(offset, dtype=float).ravel()
        w_prev_t = previous.displacement[:, 1:] if previous is not None else np.zeros((n, 2))
        # Bonded: a node sticks where it touched. One that comes into contact during this step has no anchor
        # yet (its previous position was not a contact point): tangentially free for this step, stuck from
        # the next, so the step's equations stay consistent (sticking it at its pre-contact position does not).
        # In the first step, the nodes touching from the start (zero initial gap) are anchored where they are.
        self._arriving = self.gap0 > 1e-12 if previous is None else ~np.asarray(previous.active, dtype=bool)
        f = np.zeros(3 * n) if guess is None else np.asarray(guess, dtype=float).ravel().copy()
        scale = r * max(abs(delta), 1e-12)
        history: list[float] = []
        sets_before = None
        best = (math.inf, f, None, 0)
        for it in range(1, MAX_ITERATIONS + 1):
            F, J, sets = self._residual(f, delta, w_prev_t, w0, jacobian=True)
            norm = float(np.max(np.abs(F))) / scale
            history.append(norm)
            if norm < best[0]:
                best = (norm, f, sets, it)
            # Converged when the sets have settled, or when two successive iterates both solve the equations
            # (a node exactly on the contact boundary can flip sets without changing anything).
            if norm < TOLERANCE and (sets == sets_before or (len(history) > 1 and history[-2] < TOLERANCE)):
                break
            sets_before = sets
            try:
                step = np.linalg.solve(J, -F)
            except np.linalg.LinAlgError as exc:
                raise SolverError(f"contact Newton: singular Jacobian at delta={delta:g} mm ({exc})") from exc
            f = self._line_search(f, step, delta, w_prev_t, w0, norm * scale)
        else:
            if accept is not None and best[0] < accept:
                logger.debug("contact Newton at %g mm: %d iterations without reaching %.0e; its best iterate (%.1e, "
                             "iteration %d) accepted", delta, MAX_ITERATIONS, TOLERANCE, best[0], best[3])
                _, f, sets, _ = best
                return replace(self._step(f, w0, sets, MAX_ITERATIONS), accepted=best[0])
            missed = f" (its best {best[0]:.1e}, accepted below {accept:.0e})" if accept is not None else ""
            raise SolverError(
                f"contact Newton did not converge at indentation {delta:g} mm in {MAX_ITERATIONS} iterations{missed}; "
                f"residual history {', '.join(f'{h:.1e}' for h in history[-8:])}. "
                "Hint: more load steps make each step's contact change smaller."
            )
        return self._step(f, w0, sets, it)

    def _step(self, f: np.ndarray, w0: np.ndarray, sets: tuple, iterations: int) -> ContactStep:
        n = self.n
        w = (self.C @ f + w0).reshape(n, 3)
        active, stick = sets
        return ContactStep(f.reshape(n, 3).copy(), w, np.array(active), np.array(stick), iterations)

    def _line_search(self, f: np.ndarray, step: np.ndarray, delta: float, w_prev_t: np.ndarray, w0: np.ndarray, norm0: float) -> np.ndarray:
        t = 1.0
        for _ in range(12):
            trial = f + t * step
            F, _, _ = self._residual(trial, delta, w_prev_t, w0, jacobian=False)
            if np.max(np.abs(F)) <= (1.0 - 1e-4 * t) * norm0 or norm0 == 0.0:
                return trial
            t *= 0.5
        return f + step  # a semi-smooth step may raise the residual before the sets settle: take it

    def _residual(self, f: np.ndarray, delta: float, w_prev_t: np.ndarray, w0: np.ndarray, jacobian: bool):  # noqa: ANN202
        n, C, r, mu = self.n, self.C, self.r, self.mu
        w = C @ f + w0
        fl = f.reshape(n, 3)
        wl = w.reshape(n, 3)
        p, ft = fl[:, 0], fl[:, 1:]
        g = self.gap0 + wl[:, 0] - delta
        s = wl[:, 1:] - w_prev_t
        phat = p - r * g
        active = phat > 0.0
        F = np.empty((n, 3))
        F[:, 0] = np.where(active, r * g, p)
        rows_n = 3 * np.arange(n)
        J = np.zeros((3 * n, 3 * n)) if jacobian else None
        if jacobian:
            J[rows_n[active]] = r * C[rows_n[active]]
            J[rows_n[~active], rows_n[~active]] = 1.0
        stick = np.zeros(n, dtype=bool)
        if mu == 0.0:
            F[:, 1:] = ft
            if jacobian:
                for k in (1, 2):
                    J[rows_n + k, rows_n + k] = 1.0
        else:
            z = ft - r * s
            znorm = np.linalg.norm(z, axis=1)
            if math.isfinite(mu):
                bound = mu * np.maximum(phat, 0.0)
                stick = active & (znorm <= bound)
                free = ~active
            else:
                bound = np.full(n, np.inf)
                stick = active & ~self._arriving
                free = ~stick
            slip = active & ~stick & ~free
            F[stick, 1:] = r * s[stick]
            F[free, 1:] = ft[free]
            zhat = np.zeros_like(z)
            zhat[slip] = z[slip] / znorm[slip, None]
            F[slip, 1:] = ft[slip] - bound[slip, None] * zhat[slip]
            if jacobian:
                for k in (1, 2):
                    J[rows_n[stick] + k] = r * C[rows_n[stick] + k]
                    J[rows_n[free] + k, rows_n[free] + k] = 1.0
                js = np.flatnonzero(slip)
                if js.size:
                    m = js.size
                    rows = (3 * js[:, None] + np.array([1, 2])).ravel()  # (2m,)
                    # d(phat) = e_p - r C_n ; d(z) = e_t - r C_t ; slip rows: e_t - mu zhat d(phat) - bound P d(z)
                    dphat = -r * C[3 * js]
                    dphat[np.arange(m), 3 * js] += 1.0
                    dz = (-r * C[rows]).reshape(m, 2, -1)
                    dz[np.repeat(np.arange(m), 2), np.tile([0, 1], m), rows] += 1.0
                    zh = zhat[js]
                    proj = (np.eye(2)[None] - zh[:, :, None] * zh[:, None, :]) / znorm[js, None, None]
                    block = -mu * zh[:, :, None] * dphat[:, None, :] - bound[js, None, None] * np.einsum("mab,mbn->man", proj, dz)
                    block[np.repeat(np.arange(m), 2), np.tile([0, 1], m), rows] += 1.0
                    J[rows] = block.reshape(2 * m, -1)
        sets = (tuple(active), tuple(stick))
        return F.ravel(), J, sets
