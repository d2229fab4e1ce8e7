"""The graded gel's own verification: its form against the core's assembly, a closed form, and the model."""

from __future__ import annotations

import numpy as np
import pytest
from skfem import Basis, ElementTetP2, ElementVector, FacetBasis, LinearForm, MeshTet, condense, solve

from fem.assembly import elastic_operator, lame_parameters
from fem.mesh import mesh_phantom
from fem.params import ModelConfig, PhantomParams
from targetmotion_graded_gel import GEL, GradedGel, elastic_increment


def test_a_constant_field_is_the_cores_gel_stiffness():
    """With the modulus constant, the term is the core's own gel block at that modulus (same DOF numbering)."""
    pm = mesh_phantom(PhantomParams(), refinement=0.3)
    op = elastic_operator(pm.mesh, pm.material, 3, 2)
    lam, mu = lame_parameters(np.array([0.0, 0.004, 0.0]), np.full(3, 0.3))
    core = op.stiffness(lam, mu)
    term = elastic_increment(pm.mesh, op.basis.elem, np.flatnonzero(pm.material == GEL),
                             lambda x: np.full(x.shape[1:], 0.004), 0.3)
    assert term.shape == core.shape
    assert abs(term - core).max() <= 1e-12 * abs(core).max()


def test_a_graded_column_matches_its_closed_form():
    """A column with E(z) = E0 (1 + g z), Poisson ratio 0, under a uniform end pressure: u(L) = -s ln(1 + g L) / (E0 g)."""
    e0, g, s, length = 0.01, 0.05, 1e-3, 20.0
    mesh = MeshTet.init_tensor(np.linspace(0, 2, 3), np.linspace(0, 2, 3), np.linspace(0, length, 11))
    elem = ElementTetP2()
    K = elastic_increment(mesh, elem, np.arange(mesh.t.shape[1]), lambda x: e0 * (1 + g * x[2]), 0.0)
    vtop = FacetBasis(mesh, ElementVector(elem), facets=mesh.facets_satisfying(lambda x: np.isclose(x[2], length)))

    @LinearForm
    def pressure(v, w):  # noqa: ANN001, ANN202
        return -s * v[2]

    f = pressure.assemble(vtop)
    vb = Basis(mesh, ElementVector(elem))
    fixed = np.concatenate([vb.get_dofs(lambda x: np.isclose(x[2], 0.0)).all("u^3"),  # the column slides on its base,
                            vb.get_dofs(lambda x: np.isclose(x[0], 0.0)).all("u^1"),  # on two symmetry planes
                            vb.get_dofs(lambda x: np.isclose(x[1], 0.0)).all("u^2")])
    u = solve(*condense(K, f, D=np.unique(fixed)))
    tip = vb.get_dofs(lambda x: np.isclose(x[2], length)).all("u^3")
    exact = -s * np.log(1 + g * length) / (e0 * g)
    assert u[tip] == pytest.approx(exact, rel=1e-4)
    uniform = -s * length / e0
    assert abs(exact - uniform) > 0.3 * abs(uniform)  # the grading matters here: a uniform answer would fail


def test_through_the_model_the_force_lies_between_the_uniform_gels():
    """Stiffer everywhere than the uniform gel at E0 and softer than the uniform gel at its deepest modulus."""
    from fem.model import simulate

    p = PhantomParams()
    config = ModelConfig(mesh_refinement=0.4, load_steps=3, indentation_mm=3.0, friction="bonded")
    g = 0.02
    graded = simulate(p, config.replaced(effects=({"name": "graded_gel", "params": {"gradient_per_mm": g}},)))
    soft = simulate(p, config)
    deepest = 40.0  # the cube's gel spans 40 mm below the skin
    stiff = simulate(p.replaced(gel_modulus_kpa=p.gel_modulus_kpa * (1 + g * deepest)), config)
    f = [r.steps[-1].force_n for r in (soft, graded, stiff)]
    assert f[0] < f[1] < f[2]
    assert GradedGel.is_baseline({"gradient_per_mm": 0.0})
