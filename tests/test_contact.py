"""The condensed contact solve satisfies the contact and Coulomb conditions it claims to."""

import math

import numpy as np
import pytest
from skfem import MeshTet

from fem.assembly import elastic_operator, lame_parameters
from fem.contact import ContactProblem, local_frame
from fem.errors import SolverError
from fem.linsolve import factorize


@pytest.fixture(scope="module")
def condensed():
    """Compliance of the top-face nodes of a clamped elastic block, in the frame (n = -z, t1, t2)."""
    m = MeshTet.init_tensor(*(np.linspace(0.0, 4.0, 7),) * 3)
    op = elastic_operator(m, np.zeros(m.t.shape[1], dtype=int), 1, 1)
    K = op.stiffness(*lame_parameters(np.array([1.0]), 0.3))
    x = op.basis.doflocs
    fixed_s = op.basis.get_dofs(lambda p: p[2] < 1e-9).all()
    fixed = (3 * fixed_s[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(K.shape[0]), fixed)
    index = np.full(K.shape[0], -1)
    index[free] = np.arange(free.size)
    top = np.flatnonzero((x[2] > 4.0 - 1e-9) & (np.hypot(x[0] - 2.0, x[1] - 2.0) < 1.6))
    dofs = index[(3 * top[:, None] + np.arange(3)).ravel()]
    f = factorize(K[free][:, free].tocsr(), dofs, "superlu")
    C = np.linalg.inv(f.schur).reshape(top.size, 3, top.size, 3)
    R = local_frame(np.array([0.0, 0.0, -1.0]))
    C = np.einsum("ai,minj,bj->manb", R, C, R).reshape(3 * top.size, 3 * top.size)
    # A slightly curved indentor-facing surface: the gaps grow away from the centre.
    r2 = (x[0, top] - 2.0) ** 2 + (x[1, top] - 2.0) ** 2
    return 0.5 * (C + C.T), 0.05 * r2


def _check_kkt(problem, step, delta, previous, tol=1e-7):
    p, ft = step.force[:, 0], step.force[:, 1:]
    g = problem.gap0 + step.displacement[:, 0] - delta
    scale = np.abs(p).max()
    assert (p >= -tol * scale).all()
    assert (g >= -tol * delta).all()
    assert np.abs(p * g).max() <= tol * scale * delta
    slip = step.displacement[:, 1:] - (previous.displacement[:, 1:] if previous else 0.0)
    ftn = np.linalg.norm(ft, axis=1)
    mu = problem.mu
    if mu == 0.0:
        assert np.abs(ft).max() <= tol * scale
    elif math.isinf(mu):
        # Stuck where they touched: no slip for nodes in contact since the last step; a node arriving during
        # this step is anchored at its end, and carries no tangential force until then.
        held = step.active & (previous.active if previous else problem.gap0 <= 1e-12)
        assert not held.any() or np.abs(slip[held]).max() <= tol * delta
        assert np.abs(ft[step.active & ~held]).max(initial=0.0) <= tol * scale
    else:
        assert (ftn <= mu * p + tol * scale).all()
        sliding = np.linalg.norm(slip, axis=1) > 1e-9 * delta
        # Slipping nodes carry the full friction force, opposing the slip.
        assert np.allclose(ftn[sliding], mu * p[sliding], rtol=1e-6, atol=tol * scale)
        cos = np.einsum("ij,ij->i", ft[sliding], slip[sliding]) / (
            ftn[sliding] * np.linalg.norm(slip[sliding], axis=1) + 1e-300
        )
        assert (cos[p[sliding] > tol * scale] < -1 + 1e-6).all()


@pytest.mark.parametrize("mu", [0.0, 0.1, 0.5, math.inf], ids=["frictionless", "coulomb-0.1", "coulomb-0.5", "bonded"])
def test_contact_conditions_hold_over_a_ramp(condensed, mu):
    C, gap0 = condensed
    problem = ContactProblem(C, gap0, mu)
    previous = None
    active = []
    for k in range(1, 6):
        delta = 0.03 * k
        step = problem.solve_step(delta, previous)
        _check_kkt(problem, step, delta, previous)
        active.append(step.active.sum())
        previous = step
    # The zone is solved for: on the curved surface it grows with the indentation, but not to every node.
    assert active == sorted(active) and active[0] < active[-1]


def _ramped(C, gap0, mu, steps=5):
    problem, step = ContactProblem(C, gap0, mu), None
    for k in range(1, steps + 1):
        step = problem.solve_step(0.15 * k / steps, step)
    return step


def test_coulomb_reaches_its_limits(condensed):
    C, gap0 = condensed
    frictionless, bonded = _ramped(C, gap0, 0.0), _ramped(C, gap0, math.inf)
    assert not np.allclose(frictionless.force, bonded.force, rtol=1e-3)
    assert np.allclose(_ramped(C, gap0, 1e-9).force, frictionless.force, rtol=1e-6, atol=1e-9)
    nearly_bonded = _ramped(C, gap0, 1e3)
    assert nearly_bonded.stick[nearly_bonded.active].all()
    # A very large Coulomb coefficient sticks a node where it stood the step before it touched, bonded where it
    # stands at the end of that step: the two agree to first order in the step, and converge as it shrinks.
    gaps = []
    for steps in (5, 20, 80):
        a, b = _ramped(C, gap0, 1e3, steps), _ramped(C, gap0, math.inf, steps)
        gaps.append(np.abs(a.force - b.force).max() / np.abs(b.force).max())
    assert gaps[0] < 0.05 and gaps[2] < 0.5 * gaps[0] and gaps[2] < gaps[1] + 1e-12, gaps


def test_bad_friction_and_shape_are_refused(condensed):
    C, gap0 = condensed
    with pytest.raises(ValueError, match="friction"):
        ContactProblem(C, gap0, -0.1)
    with pytest.raises(ValueError, match="compliance"):
        ContactProblem(C[:-3, :-3], gap0, 0.1)


def test_non_convergence_reports_the_step(condensed, monkeypatch):
    C, gap0 = condensed
    import fem.contact

    monkeypatch.setattr(fem.contact, "MAX_ITERATIONS", 1)
    with pytest.raises(SolverError, match=r"indentation 0.5 mm .* residual history"):
        ContactProblem(C, gap0, 0.3).solve_step(0.5, None)


def test_a_cycle_on_an_indefinite_tangent_is_accepted_at_its_best_iterate(condensed):
    """A contact solve captured from the large-deformation hemisphere at 3.9 mm (sharp rim, Coulomb 0.1): the
    condensed tangent is indefinite and the semi-smooth Newton cycles between two sets, one iterate's residual
    4.3e-7. Without ``accept`` it fails, and the error names the best residual when ``accept`` was missed; with
    1e-5 the best iterate comes back, marked, its sets those of its forces, and the contact conditions hold to
    1e-5."""
    from pathlib import Path

    import fem.contact
    from fem.contact import ContactStep

    d = np.load(Path(__file__).parent / "data" / "contact_cycle_hemisphere.npz")
    assert np.linalg.eigvalsh(d["C"]).min() < 0  # the loss of stability the cycle comes from
    previous = ContactStep(d["prev_force"], d["prev_displacement"], d["prev_active"], d["prev_stick"], 1)
    problem = ContactProblem(d["C"], d["gap0"], float(d["mu"]))
    delta = float(d["delta"])
    args = (delta, previous, d["guess"], d["offset"])
    with pytest.raises(SolverError, match=r"did not converge at indentation 3.9 mm in 60 iterations; residual history"):
        problem.solve_step(*args)
    with pytest.raises(SolverError, match=r"its best 4.3e-07, accepted below 1e-08"):
        problem.solve_step(*args, accept=1e-8)
    step = problem.solve_step(*args, accept=1e-5)
    assert 1e-10 < step.accepted < 1e-6 and step.iterations == fem.contact.MAX_ITERATIONS
    F, _, sets = problem._residual(step.force.ravel(), delta, previous.displacement[:, 1:], d["offset"].ravel(), jacobian=False)
    assert np.abs(F).max() / (problem.r * delta) == pytest.approx(step.accepted, rel=1e-12)
    assert np.array_equal(step.active, sets[0]) and np.array_equal(step.stick, sets[1])
    _check_kkt(problem, step, delta, previous, tol=1e-5)
    converged = ContactProblem(*condensed, 0.3).solve_step(0.5, None, accept=1e-5)
    assert math.isnan(converged.accepted)  # a converged solve is not marked
    for bad in (0.0, 1e-12, 1.0, math.nan):
        with pytest.raises(ValueError, match=r"accept: got .*; allowed: None or a number in \(1e-10, 1\)"):
            problem.solve_step(*args, accept=bad)
