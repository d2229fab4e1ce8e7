"""The vectorised, material-split stiffness against scikit-fem's generic assembly."""

import numpy as np
import pytest
from skfem import MeshTet

from fem.assembly import elastic_operator, lame_parameters, naive_stiffness


@pytest.fixture(scope="module")
def mesh():
    return MeshTet.init_tensor(*(np.linspace(0.0, 2.0, 5),) * 3)


@pytest.mark.parametrize("order", [1, 2], ids=["P1", "P2"])
def test_matches_generic_assembly(mesh, order):
    rng = np.random.default_rng(1)
    material = rng.integers(0, 3, mesh.t.shape[1])
    E = np.array([0.5, 0.01, 2.0])
    nu = 0.3
    K = elastic_operator(mesh, material, 3, order).stiffness(*lame_parameters(E, nu))
    K_ref, _ = naive_stiffness(mesh, E[material], nu, order)
    assert abs(K - K_ref).max() <= 1e-12 * abs(K_ref).max()


def test_stiffness_is_linear_in_moduli_without_reassembly(mesh):
    material = np.random.default_rng(2).integers(0, 3, mesh.t.shape[1])
    op = elastic_operator(mesh, material, 3, 2)
    E = np.array([0.5, 0.01, 2.0])
    K1 = op.stiffness(*lame_parameters(E, 0.3))
    K3 = op.stiffness(*lame_parameters(3.0 * E, 0.3))
    assert abs(K3 - 3.0 * K1).max() <= 1e-12 * abs(K3).max()


def test_rigid_body_modes_are_in_the_kernel(mesh):
    op = elastic_operator(mesh, np.zeros(mesh.t.shape[1], dtype=int), 1, 2)
    K = op.stiffness(*lame_parameters(np.array([1.0]), 0.3))
    x = op.basis.doflocs
    modes = []
    for i in range(3):
        t = np.zeros_like(x)
        t[i] = 1.0
        modes.append(t)
    for i, j in [(0, 1), (1, 2), (2, 0)]:
        r = np.zeros_like(x)
        r[i], r[j] = -x[j], x[i]
        modes.append(r)
    for m in modes:
        u = m.T.ravel()  # vector DOF 3 s + i
        assert np.abs(K @ u).max() <= 1e-10 * abs(K).max() * np.abs(u).max()


def test_rejects_wrong_material_shape(mesh):
    with pytest.raises(ValueError, match="material"):
        elastic_operator(mesh, np.zeros(3, dtype=int), 1, 2)
