"""Large deformation: geometric nonlinearity with a compressible neo-Hookean material (total Lagrangian).

Each material keeps its Young's modulus and Poisson ratio through the Lamé parameters of the strain energy

    W(F) = mu/2 (I_1 - 3) - mu ln J + lambda/2 (ln J)^2,   P = mu (F - F^-T) + lambda ln J F^-T,

which linearises to the baseline's linear elasticity, so a small indentation gives the baseline's answer.
Every load step of the 20-step ramp is solved by Newton's method with the contact in it: the tangent is
factorised and condensed onto the contact DOFs (as the linear model does once), the out-of-balance force
becomes a displacement offset of the contact solve, and the contact forces and the displacement increment
come out together. The indentor's flat face stays normal to its axis, so the gap along the axis is exact in
the deformed configuration; the candidate nodes are those under the face in the reference one. Each load
step starts from the last step's increment extrapolated (``PREDICTOR``; the converged state where that inverts
an element, or after a step that had to be cut; a predicted step that fails is cut like any other, its halves
started from the converged state). A tangent is kept across iterations and load steps, its iteration accelerated
by Anderson mixing (``fem.anderson``: the kept tangent drifts mostly beside the rim, a few modes that the mixing
removes; the mixing's differences carry over from one load step to the next until the tangent is refactorised,
so a step's first iterate is already extrapolated); it is refactorised (in
place, the ordering kept) when an iteration reduces the residual by less than ``REFACTOR_RATIO`` (not
counting a step's first, which meets the new indentation), and factorised as symmetric indefinite where it
has lost definiteness. A step that fails (``MAX_ITERATIONS``, a stall of
``STALL_ITERATIONS`` iterations without progress, a contact solve that does not converge, an inverted
element) is cut in two from the last converged state, its halves solved by full Newton (a fresh tangent at
the start, another whenever the residual falls by less than ``NEWTON_RATIO``), up to ``MAX_CUTS`` times
deep; past that a ``SolverError``
names the step, the residual history and a hint, never a hang, and carries the converged steps
(``partial``). With ``rupture`` on, the load step in which the force or the skin's strain passes its threshold
is replaced by the rupture and the surface's release (``Release``); the steps after it hold the released state.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import brentq
from skfem import Basis

from fem.anderson import Anderson
from fem.assembly import BlockPattern, lame_parameters, shape_gradients
from fem.effects.base import DiagnosisGrid, Effect, Physics
from fem.effects.rupture import rupture_outputs
from fem.errors import SolverError

logger = logging.getLogger(__name__)

DIM = 3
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


class LargeDeformation(Effect):
    name = "large_deformation"
    description = "geometric nonlinearity: compressible neo-Hookean material, total Lagrangian, Newton per load step"
    revealed_by = ("large indentation", "force")
    diagnosis = DiagnosisGrid(parameter=None, values=(None,))
    cost = "nonlinear"
    incompatible = {
        "viscoelastic": "finite-strain viscoelasticity is not implemented (the Prony integrator is linear)",
        "near_incompressible": "the mean-dilatation formulation is linear; a finite-strain mixed element is not implemented",
        "interface_slip": "the interface tie is linearised about the reference configuration",
    }

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return False

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        return physics.set(cls.name, large_deformation=True)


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


def element_lame(pm, physics: Physics) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    from fem.body import moduli

    p = physics.phantom
    lam, mu = lame_parameters(moduli(p), np.full(3, p.poisson_ratio))
    return lam[pm.material], mu[pm.material]


def solve_large_deformation(params, physics: Physics, config, *, keep_field: bool = True):  # noqa: ANN001, ANN201
    """The FE run of ``physics`` with geometric nonlinearity (see module); returns a ``fem.model.Solution``."""
    from fem.body import build_body
    from fem.contact import ContactProblem, ContactStep, local_frame
    from fem.contact_zone import MultiplierMap, contact_zone
    from fem.effects.gravity import body_force_vector
    from fem.effects.rupture import SkinStrain, check_unloaded_strain, rupture_excess
    from fem.mesh import mesh_phantom
    from fem.model import TRACKED_POINTS, Solution, _image_frame, step_record, tracked_points
    from fem.result import FEResult, model_version_of

    timings: dict[str, float] = {}
    t_start = tic = time.perf_counter()
    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    timings["mesh"] = time.perf_counter() - tic

    tic = time.perf_counter()
    body = build_body(pm, physics, config.element_order, stiffness=False)  # support, springs, reduction
    basis = body.basis
    ns = basis.N
    material = NeoHookean(basis, *element_lame(pm, physics))
    zone = contact_zone(pm, basis, config.element_order, config.indentation_mm, physics.indentor_edge_radius_mm)
    contact_dofs = body.zone_dofs(zone)
    R = local_frame(pm.geometry.axis)
    probe = body.probe_matrix(tracked_points(pm))
    f_body = body.reduce(body_force_vector(basis, physics.body_force)) if physics.body_force is not None else np.zeros(body.n)
    timings["assembly"] = time.perf_counter() - tic

    newton = Newton(body, material, MultiplierMap(zone.weights, R, contact_dofs, body.n), config.solver)
    frame = _image_frame(pm)
    outputs: dict[str, Any] = {}
    steps, iterations = [], []
    tic = time.perf_counter()
    try:
        q = np.zeros(body.n)
        gap0 = zone.gap0
        face_shift = 0.0
        intrusion = RimIntrusion(pm, basis, zone, physics.indentor_edge_radius_mm)
        outputs["rim_intrusion_mm"] = []
        if physics.body_force is not None:
            # Preload: the weight in its own ramp, before the indentor touches.
            for k in range(1, 6):
                q, _, _ = newton.step(q, f_body * k / 5, None, 0.0, None, f"gravity preload step {k}/5")
            w_pre = newton.zmap.displacement(q)
            gap0 = gap0 + w_pre[:, 0]
            face_shift = float(gap0.min())
            gap0 = gap0 - face_shift  # the indentor is placed against the preloaded skin
            d_pre = (probe @ q).reshape(-1, DIM) @ frame.T
            outputs["gravity_target_displacement_mm"] = [float(c) for c in d_pre[:TRACKED_POINTS].mean(axis=0)]
        q_pre = q.copy()
        w_ref = newton.zmap.displacement(q_pre)
        previous: ContactStep | None = None
        problem = lambda C: ContactProblem(C, gap0, physics.friction)  # noqa: E731
        before: np.ndarray | None = None  # the converged state a step before ``q``
        face = 0.0  # where the indentor's face stands: the indentation, until the skin ruptures
        ruptured = False
        skin = SkinStrain(basis, pm.material, large=True) if math.isfinite(physics.rupture_strain_threshold) else None

        def strain(q_s: np.ndarray) -> tuple[float, np.ndarray | None]:  # the skin's largest strain and where
            return (0.0, None) if skin is None else skin.largest(body.expand(q_s).reshape(-1, DIM))

        def excess(q_s: np.ndarray, c_s: ContactStep | None) -> float:  # past a threshold: >= 0
            return rupture_excess(physics, 0.0 if c_s is None else c_s.normal_force, strain(q_s)[0])

        measured = strain(q)
        if skin is not None:
            check_unloaded_strain(physics, measured[0])
            outputs["skin_strain"] = []
        for k in range(1, config.load_steps + 1):
            delta = config.indentation_mm * k / config.load_steps
            where = f"load step {k}/{config.load_steps} ({delta:g} mm)"
            its = 0
            if not ruptured:
                # Predictor: the last step's increment again (equal steps), as Abaqus/Standard extrapolates by default.
                guess = None if before is None or not PREDICTOR else 2.0 * q - before
                cuts_before = newton.cuts
                q_new, contact, its = newton.advance(q, f_body, problem, face, delta, previous, where, w_ref, guess=guess)
                measured = strain(q_new)
                if rupture_excess(physics, contact.normal_force, measured[0]) > 0.0:
                    release = Release(newton, f_body, problem, w_ref, excess, physics.rupture_residual_fraction, where,
                                      outputs, strain if skin is not None else None)
                    q, contact, face = release(q, previous, face, delta, (q_new, contact))
                    measured = strain(q)
                    its += release.iterations
                    ruptured = True
                else:
                    before, q, face = (q if newton.cuts == cuts_before else None), q_new, delta
            # Past the rupture the tissue carries the cutting force at the same face position, in the same state
            # (no rate effect in the large deformation): the rest of the indentor's travel is penetration.
            d = (probe @ (q - q_pre)).reshape(-1, DIM) @ frame.T
            steps.append(step_record(d, contact, zone, delta, penetration_mm=delta - face if ruptured else 0.0))
            outputs["rim_intrusion_mm"].append(intrusion.depth(body.expand(q).reshape(-1, DIM), face + face_shift))
            if skin is not None:
                outputs["skin_strain"].append(measured[0])
            iterations.append(its)
            previous = contact
    except SolverError as exc:
        if not steps:
            raise
        exc.partial = FEResult(
            params=params, config=config, steps=tuple(steps), dofs=DIM * ns, elements=pm.mesh.t.shape[1],
            timings_s={"total": time.perf_counter() - t_start}, contact_iterations=tuple(iterations),
            model_version=model_version_of(physics.phantom), effect_outputs=outputs,
        )
        try:
            note = strain_note(material, body.expand(q).reshape(-1, DIM), pm, steps[-1].indentation_mm, physics.indentor_edge_radius_mm)
        except Exception as extra:  # noqa: BLE001 - the note must never hide the solver's own error
            logger.debug("large deformation: no strain note (%s)", extra)
        else:
            exc.args = (f"{exc.args[0]}. {note}",)
        raise
    finally:
        newton.close()
    timings["newton"] = time.perf_counter() - tic
    timings.update({f"newton_{part}": seconds for part, seconds in newton.seconds.items()})
    outputs["newton_iterations"] = int(sum(iterations))
    outputs["tangent_factorizations"] = newton.factorizations
    outputs["indefinite_tangents"] = newton.indefinite_tangents
    outputs["step_cuts"] = newton.cuts
    outputs["substitutions"] = newton.substitutions
    outputs["contact_accepts"] = newton.contact_accepts
    outputs["predictor_rejections"] = newton.predictor_rejections
    timings["total"] = time.perf_counter() - t_start
    result = FEResult(
        params=params, config=config, steps=tuple(steps), dofs=DIM * ns, elements=pm.mesh.t.shape[1], timings_s=timings,
        contact_iterations=tuple(iterations), model_version=model_version_of(physics.phantom), effect_outputs=outputs,
    )
    return Solution(result, pm, basis, body.expand(q).reshape(ns, DIM).T if keep_field else None)


class Release:
    """The skin's rupture under large deformation (``fem.effects.rupture``'s force-release model): the face
    position in the step at which the force or the skin's strain reaches its threshold (``excess``, of a state
    ``(q, contact)``), by Brent's method on the face position from the converged state before the step; then the
    surface relaxes, the face drawn back in steps of the ramp's size from there until the force falls to the cutting
    force (``residual_fraction`` of the force at puncture), which Brent's method finds within the last of them. Every
    trial is a Newton solve from the last converged state."""

    XTOL_MM = 1e-5
    """Brent's tolerance on the face position: with the production cube's stiffness, about 0.1 N/mm, the force
    found is within 1e-6 N, below what the Newton tolerance leaves (the linear model's, whose trials are cheap,
    is 1e-9 mm)."""

    def __init__(self, newton: Newton, f_ext: np.ndarray, problem_of, w_ref, excess, residual_fraction: float,  # noqa: ANN001
                 where: str, outputs: dict[str, Any], strain_of=None) -> None:  # noqa: ANN001
        self.newton, self.f_ext, self.problem_of, self.w_ref = newton, f_ext, problem_of, w_ref
        self.excess, self.fraction, self.strain_of = excess, residual_fraction, strain_of
        self.residual = math.nan
        self.where, self.outputs = where, outputs
        self.iterations = 0

    def _where(self, q, contact, face, excess, lo, hi, what, sought, known):  # noqa: ANN001, ANN202
        """``(q, contact step, face)`` where ``excess(q, contact)``, increasing with the face position, reaches zero
        (``sought``, for the error), the face between ``lo`` and ``hi``, solved from the converged state ``(q,
        contact)`` at ``face`` (``contact`` None: the unloaded start, no force); ``known``: states already solved, by
        face position."""
        solved: dict[float, tuple[np.ndarray, Any]] = dict(known)
        solved[face] = (q, contact)

        def at(d: float) -> float:
            if d not in solved:
                q_d, c_d, its = self.newton.advance(q, self.f_ext, self.problem_of, face, d, contact,
                                                    f"{self.where}, {what} at {d:.6g} mm", self.w_ref)
                self.iterations += its
                solved[d] = (q_d, c_d)
            return excess(*solved[d])

        if at(lo) >= 0.0:
            found = lo
        else:
            try:
                found = brentq(at, lo, hi, xtol=self.XTOL_MM)
            except (ValueError, RuntimeError) as exc:
                raise SolverError(f"large deformation: {what} at {self.where}: {sought} not found between {lo:.6g} "
                                  f"and {hi:.6g} mm ({exc})") from exc
        at(found)  # brentq returns a point it evaluated: a cache hit, kept in case it ever does not
        return (*solved[found], found)

    def __call__(self, q, contact, face, delta, solved_at_delta):  # noqa: ANN001, ANN201
        """The state after the rupture within the step from ``face`` (converged ``q``, ``contact``; ``None`` before
        any load) to ``delta``, where the step's own solve ``solved_at_delta`` passed a threshold."""
        q, contact, rupture_mm = self._where(q, contact, face, self.excess, face, delta, "the rupture",
                                             "the face position where the force or the skin's strain reaches its "
                                             "threshold", {delta: solved_at_delta})
        strain = None if self.strain_of is None else self.strain_of(q)
        self.outputs.update(rupture_outputs(rupture_mm, contact.normal_force, strain))
        self.residual = self.fraction * contact.normal_force
        hi, step = rupture_mm, delta - face
        if self.fraction >= 1.0:  # residual fraction 1: the surface stays where it ruptured
            return q, contact, hi
        while contact.normal_force > self.residual:
            lo = max(hi - step, 0.0)
            q_lo, c_lo, its = self.newton.advance(q, self.f_ext, self.problem_of, hi, lo, contact,
                                                  f"{self.where}, the release to {lo:.6g} mm", self.w_ref)
            self.iterations += its
            if c_lo.normal_force <= self.residual:
                return self._where(q, contact, hi, lambda q_d, c_d: c_d.normal_force - self.residual, lo, hi,
                                   "the release", f"the cutting force of {self.residual:.4g} N", {lo: (q_lo, c_lo)})
            if lo == 0.0:
                raise SolverError(f"large deformation: the release at {self.where}: the face drawn back to 0 mm still "
                                  f"carries {c_lo.normal_force:.4g} N, above the cutting force {self.residual:.4g} N")
            q, contact, hi = q_lo, c_lo, lo
        return q, contact, hi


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
        from fem.effects.indentor_edge import edge_setback

        x = self.x0 + np.asarray(u)[self.outside]
        r, R = self.g.radial_distance(x), self.g.indentor_radius_mm
        face = face_at + self.depth_offset - edge_setback(r, R, self.edge_radius_mm)  # the face's surface at r
        return np.minimum(R - r, face - self.g.initial_gap(x))

    def depth(self, u: np.ndarray, face_at: float) -> float:
        """The largest intrusion (0 when no node intrudes)."""
        return float(max(self.depths(u, face_at).max(initial=0.0), 0.0))


RIM_BAND = (0.7, 1.3)
"""Distances from the indentor's axis, in indentor radii, that count as beside its rim."""


def strain_note(material: NeoHookean, u: np.ndarray, pm, depth: float, edge_radius_mm: float = 0.0) -> str:  # noqa: ANN001 - a PhantomMesh
    """Where the last converged state strained most, for a failure's message, with each place's distance from the
    indentor's axis in indentor radii, and whether the element where ``J`` is least was distorted at rest (its
    mean-ratio quality against its material's: ``QUALITY_PERCENTILE``); when the largest stretch lies beside the rim,
    the hint that goes with it."""
    from fem.mesh import MATERIALS, element_quality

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
        from fem.linsolve import factorize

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
