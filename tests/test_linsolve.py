"""Factorisations with the Schur complement on the contact DOFs."""

import numpy as np
import pytest
import scipy.sparse as sp
from skfem import MeshTet

from fem.assembly import elastic_operator, lame_parameters
from fem.errors import SolverError
from fem.linsolve import factorize, pardiso_available

needs_mkl = pytest.mark.skipif(not pardiso_available(), reason="MKL PARDISO (pypardiso) not available")


def _clamped_block():
    m = MeshTet.init_tensor(*(np.linspace(0.0, 4.0, 5),) * 3)
    op = elastic_operator(m, np.zeros(m.t.shape[1], dtype=int), 1, 2)
    K = op.stiffness(*lame_parameters(np.array([1.0]), 0.3))
    fixed_s = op.basis.get_dofs(lambda x: x[2] < 1e-9).all()
    fixed = (3 * fixed_s[:, None] + np.arange(3)).ravel()
    free = np.setdiff1d(np.arange(K.shape[0]), fixed)
    return K[free][:, free].tocsr(), K


@pytest.mark.parametrize("solver", [pytest.param("pardiso", marks=needs_mkl), "superlu"])
def test_schur_complement_and_solves(solver):
    K, _ = _clamped_block()
    rng = np.random.default_rng(0)
    dofs = rng.choice(K.shape[0], 30, replace=False)  # unsorted on purpose
    f = factorize(K, dofs, solver)
    # Reference Schur complement: the inverse of the compliance block.
    e = np.zeros((K.shape[0], dofs.size))
    e[dofs, np.arange(dofs.size)] = 1.0
    compliance = np.linalg.solve(K.toarray(), e)[dofs]
    assert np.allclose(f.schur, np.linalg.inv(compliance), rtol=1e-9, atol=1e-9 * np.abs(f.schur).max())
    b = rng.standard_normal((K.shape[0], 4))
    x = f.solve(b)
    assert np.linalg.norm(K @ x - b) <= 1e-10 * np.linalg.norm(b)
    x1 = f.solve(b[:, 0])
    assert x1.shape == (K.shape[0],)
    assert np.allclose(x1, x[:, 0])
    f.close()


@needs_mkl
def test_unsupported_body_is_a_solver_error():
    _, K_free_floating = _clamped_block()
    with pytest.raises(SolverError, match="PARDISO"):
        factorize(K_free_floating.tocsr() + 0.0 * sp.eye(K_free_floating.shape[0]), np.arange(3), "pardiso")


def test_unknown_solver_named():
    K, _ = _clamped_block()
    with pytest.raises(ValueError, match="solver: got 'cg'"):
        factorize(K, np.arange(3), "cg")


@needs_mkl
def test_symmetric_indefinite_factorisation():
    """A stiffness shifted past its lowest eigenvalues (a tangent past a loss of stability): Cholesky refuses
    it, the LDL^T factorisation solves it and condenses it exactly."""
    K, _ = _clamped_block()
    lowest = np.linalg.eigvalsh(K.toarray())[:3]
    Kind = (K - 0.5 * (lowest[1] + lowest[2]) * sp.eye(K.shape[0])).tocsr()  # two negative eigenvalues
    dofs = np.random.default_rng(1).choice(K.shape[0], 24, replace=False)
    with pytest.raises(SolverError, match="not positive definite"):
        factorize(Kind, dofs, "pardiso")
    f = factorize(Kind, dofs, "pardiso", definite=False)
    assert f.negative_eigenvalues == 2
    interior = np.setdiff1d(np.arange(K.shape[0]), dofs)
    A = Kind.toarray()
    reference = A[np.ix_(dofs, dofs)] - A[np.ix_(dofs, interior)] @ np.linalg.solve(A[np.ix_(interior, interior)], A[np.ix_(interior, dofs)])
    assert np.allclose(f.schur, reference, rtol=1e-8, atol=1e-8 * np.abs(reference).max())
    b = np.random.default_rng(2).standard_normal(K.shape[0])
    assert np.linalg.norm(Kind @ f.solve(b) - b) <= 1e-8 * np.linalg.norm(b)
    f.close()


@needs_mkl
def test_refactor_in_place_reuses_the_pattern():
    K, _ = _clamped_block()
    dofs = np.arange(0, 60, 5)
    f = factorize(K, dofs, "pardiso")
    K2 = (K + sp.diags(np.linspace(0.1, 1.0, K.shape[0]))).tocsr()
    assert f.refactor(K2)
    fresh = factorize(K2, dofs, "pardiso")
    assert np.allclose(f.schur, fresh.schur, rtol=1e-10, atol=1e-12)
    b = np.random.default_rng(3).standard_normal(K.shape[0])
    assert np.allclose(f.solve(b), fresh.solve(b), rtol=1e-10, atol=1e-12)
    # Entries that are exactly zero may be missing (a tangent at rest): still the same pattern.
    sparse = K2.copy()
    sparse.data[np.abs(sparse.data) < 0.3 * np.abs(sparse.data).max()] = 0.0
    sparse.eliminate_zeros()
    sparse = (sparse + sp.diags(np.full(K.shape[0], 10.0))).tocsr()
    assert f.refactor(sparse)
    assert np.linalg.norm(sparse @ f.solve(b) - b) <= 1e-9 * np.linalg.norm(b)
    # A new entry outside the pattern: refused, nothing done.
    wider = (K2 + sp.csr_matrix(([1e-3, 1e-3], ([0, K.shape[0] - 1], [K.shape[0] - 1, 0])), shape=K.shape)).tocsr()
    assert not f.refactor(wider)
    assert np.linalg.norm(sparse @ f.solve(b) - b) <= 1e-9 * np.linalg.norm(b)  # the factor kept
    f.close()
    fresh.close()


@pytest.mark.parametrize("solver, definite", [pytest.param("pardiso", True, marks=needs_mkl),
                                              pytest.param("pardiso", False, marks=needs_mkl), ("superlu", True)])
def test_condensed_solve_adds_the_load_of_the_schur_part(solver, definite):
    """One solve with a load on the Schur DOFs that depends on the rest's solution there (the contact);
    ``definite=False`` on an indefinite shift of the stiffness."""
    K, _ = _clamped_block()
    if not definite:
        lowest = np.linalg.eigvalsh(K.toarray())[:2]
        K = (K - lowest.mean() * sp.eye(K.shape[0])).tocsr()
    rng = np.random.default_rng(4)
    dofs = rng.choice(K.shape[0], 18, replace=False)
    f = factorize(K, dofs, solver, definite=definite)
    b = rng.standard_normal(K.shape[0])
    A = rng.standard_normal((dofs.size, dofs.size))
    seen = []

    def correct(x_s):
        seen.append(x_s.copy())
        return A @ x_s

    x = f.solve_condensed(b, correct)
    x0 = f.solve(b)
    assert np.allclose(seen[0], x0[dofs], rtol=1e-10, atol=1e-12)
    e = np.zeros(K.shape[0])
    e[dofs] = A @ x0[dofs]
    assert np.allclose(x, f.solve(b + e), rtol=1e-9, atol=1e-11)
    f.close()


@needs_mkl
def test_refactor_on_a_seen_pattern_gathers_its_upper_triangle():
    """A tangent reassembled on one canonical pattern: the upper triangle is gathered, and the factor is that
    of a fresh factorisation; a matrix on another pattern in between does not confuse the cache."""
    K, _ = _clamped_block()
    dofs = np.arange(0, 60, 5)
    f = factorize(K, dofs, "pardiso")
    b = np.random.default_rng(4).standard_normal(K.shape[0])
    for scale in (1.5, 2.0):
        K2 = sp.csr_matrix((K.data * scale, K.indices, K.indptr), shape=K.shape)  # the same index arrays
        K2.data[K2.indptr[:-1]] += 0.1  # a change that is not a scaling
        assert f.refactor(K2)
        fresh = factorize(K2, dofs, "pardiso")
        assert np.allclose(f.schur, fresh.schur, rtol=1e-10, atol=1e-12)
        assert np.allclose(f.solve(b), fresh.solve(b), rtol=1e-10, atol=1e-12)
        fresh.close()
        dense = K2.toarray()
        other = sp.csr_matrix(dense * (np.abs(dense) > 0.3 * np.abs(dense).max()) + 10.0 * np.eye(K.shape[0]))  # fewer entries
        assert f.refactor(other)
        assert np.linalg.norm(other @ f.solve(b) - b) <= 1e-9 * np.linalg.norm(b)
    f.close()


@needs_mkl
def test_an_fe_run_holds_openblas_to_one_thread_and_leaves_mkl(monkeypatch):
    """``fem.threads``: during a run (a large-deformation one, sampled at each residual) OpenBLAS (numpy's and
    SciPy's) has one thread, MKL the threads it had; after it both are as they were, also when two runs overlap in
    two threads (held until the last one ends); with ``OPENBLAS_THREADS`` None nothing changes."""
    import threading

    import scipy.linalg  # noqa: F401 - SciPy's own OpenBLAS loaded, as in a run
    from threadpoolctl import threadpool_info, threadpool_limits

    import fem.newton as ld
    import fem.threads
    from fem import ModelConfig, PhantomParams
    from fem.model import solve

    def threads() -> dict[str, set[int]]:
        out: dict[str, set[int]] = {}
        for lib in threadpool_info():
            if lib["internal_api"] in ("openblas", "mkl"):
                out.setdefault(lib["internal_api"], set()).add(lib["num_threads"])
        return out

    seen: list[dict[str, set[int]]] = []
    residual = ld.Newton._residual_tangent

    def recording(self, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen.append(threads())
        return residual(self, *args, **kwargs)

    monkeypatch.setattr(ld.Newton, "_residual_tangent", recording)
    config = ModelConfig(mesh_refinement=0.3, load_steps=2, indentation_mm=1.0)
    with threadpool_limits(limits=2, user_api="blas"):  # two threads each to start with, whatever the environment says
        before = threads()
        if before.get("openblas") != {2}:
            pytest.skip(f"no OpenBLAS with a pool of two threads here ({before})")
        solve(PhantomParams(), config.replaced(effects=({"name": "large_deformation"},)), keep_field=False)
        assert seen and all(s["openblas"] == {1} and s.get("mkl") == before.get("mkl") for s in seen)
        assert threads() == before

        # Two overlapping runs in two threads: held while either runs, restored when the last one ends.
        inside, started, release = [], threading.Event(), threading.Event()

        def first() -> None:
            with fem.threads.fe_threads():
                started.set()
                release.wait(30)

        worker = threading.Thread(target=first)
        worker.start()
        started.wait(30)
        solve(PhantomParams(), config, keep_field=False)
        inside.append(threads())
        release.set()
        worker.join(30)
        assert inside[0]["openblas"] == {1}  # the first run still going when the second ended
        assert threads() == before

        monkeypatch.setattr(fem.threads, "OPENBLAS_THREADS", None)
        seen.clear()
        solve(PhantomParams(), config.replaced(effects=({"name": "large_deformation"},)), keep_field=False)
        assert seen and all(s == before for s in seen)
