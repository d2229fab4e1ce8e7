"""Sparse factorisations that also condense the stiffness onto the contact DOFs.

The contact problem lives on a few hundred DOFs under the indentor; everything else is linear. So the
solver factorises the (support-constrained) stiffness once and hands back the Schur complement
``S = K_cc - K_ci K_ii^-1 K_ic`` on the contact DOFs, plus full solves for the tracked points and the
field. With MKL PARDISO the Schur complement comes out of the factorisation itself (``iparm[35]``, the
contact DOFs ordered last), at almost no extra cost; the SuperLU fallback (SciPy) gets it column by column
and is the slow reference.
"""

from __future__ import annotations

import ctypes
import functools
import logging
from typing import Protocol

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fem.errors import SolverError

logger = logging.getLogger(__name__)


def csr_keys(indptr: np.ndarray, indices: np.ndarray, n: int) -> np.ndarray:
    """``row * n + column`` of each stored entry of a CSR sparsity (sorted when the matrix is canonical)."""
    return np.repeat(np.arange(len(indptr) - 1, dtype=np.int64), np.diff(indptr)) * n + np.asarray(indices, dtype=np.int64)


def entry_positions(pattern_keys: np.ndarray, keys: np.ndarray) -> np.ndarray | None:
    """Where each of ``keys`` lies in the sorted ``pattern_keys`` (both from ``csr_keys``); ``None`` if any is
    not there."""
    if not pattern_keys.size:
        return None if keys.size else np.zeros(0, dtype=np.int64)
    at = np.minimum(np.searchsorted(pattern_keys, keys), pattern_keys.size - 1)
    return at if np.array_equal(pattern_keys[at], keys) else None


class Factorization(Protocol):
    schur: np.ndarray
    """Dense stiffness condensed onto the Schur DOFs, in the order they were given."""

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``K^-1 b`` for ``b`` of shape (n,) or (n, k)."""

    def solve_condensed(self, b: np.ndarray, correct) -> np.ndarray:  # noqa: ANN001
        """``K^-1 (b + E correct(x_s))`` with ``x_s`` the Schur DOFs' part of ``K^-1 b``."""

    def close(self) -> None:
        """Release the factor."""


@functools.lru_cache(maxsize=1)
def _mkl_pardiso():  # noqa: ANN202 - a ctypes function
    """MKL's ``pardiso`` entry point, found once per process the way pypardiso finds it."""
    import pypardiso  # MKL; only on x86_64

    fn = pypardiso.PyPardisoSolver().libmkl.pardiso
    fn.restype = None
    return fn


class PardisoSchur:
    """MKL PARDISO with the Schur complement on ``schur_dofs``: Cholesky (SPD, METIS ordering), or, with
    ``definite=False``, Bunch-Kaufman LDL^T for a symmetric indefinite matrix (a finite-strain tangent past
    a loss of stability), with scaling and weighted matching as MKL recommends for it."""

    def __init__(self, K: sp.csr_matrix, schur_dofs: np.ndarray, definite: bool = True) -> None:
        self._lib = _mkl_pardiso()
        self.definite = definite
        self._pt = np.zeros(64, dtype=np.int64)
        self._iparm = np.zeros(64, dtype=np.int32)
        for one_based, value in {
            1: 1,  # supply all iparm values
            2: 2,  # METIS nested dissection
            8: 0,  # no iterative refinement (the split solve 331/333 cannot refine)
            10: 8,  # pivot perturbation 1e-8 (indefinite only; the perturbed count is logged)
            11: 0 if definite else 1,  # symmetric scaling
            13: 0 if definite else 1,  # weighted matching
            36: 2 if len(schur_dofs) else 0,  # Schur complement, and keep the factor for later solves
        }.items():
            self._iparm[one_based - 1] = value
        self._pattern_seen = None
        self._upper = self._upper_of(K)
        self._n = K.shape[0]
        self._ia = (self._upper.indptr + 1).astype(np.int32)
        self._ja = (self._upper.indices + 1).astype(np.int32)
        self._keys: np.ndarray | None = None
        self._dofs = np.asarray(schur_dofs, dtype=np.int64)
        # PARDISO orders the Schur block by increasing DOF; the caller's order and back.
        self._order = np.argsort(self._dofs)
        self._inverse = np.empty_like(self._order)
        self._inverse[self._order] = np.arange(self._order.size)
        self._sorted_dofs = self._dofs[self._order]
        self._perm = np.zeros(self._n, dtype=np.int32)
        self._perm[self._dofs] = 1
        self._factorize(12)

    def refactor(self, K: sp.csr_matrix) -> bool:
        """Factorise new values in place, reusing the ordering and the symbolic analysis (PARDISO phase 22
        only), when ``K``'s entries lie in the first matrix's sparsity pattern (entries that are exactly zero
        may be missing from either); ``False``, nothing done, when they do not. On a ``SolverError`` the old
        factor is gone."""
        upper = self._upper_of(K)
        if upper.shape != self._upper.shape:
            return False
        if not (np.array_equal(upper.indptr + 1, self._ia) and np.array_equal(upper.indices + 1, self._ja)):
            if self._keys is None:
                self._keys = csr_keys(self._ia - 1, self._ja - 1, self._n)
            at = entry_positions(self._keys, csr_keys(upper.indptr, upper.indices, self._n))
            if at is None:
                return False
            data = np.zeros(self._keys.size)
            data[at] = upper.data
            upper = sp.csr_matrix((data, self._ja - 1, self._ia - 1), shape=upper.shape)
        self._upper = upper
        self._factorize(22)
        return True

    def _upper_of(self, K: sp.csr_matrix) -> sp.csr_matrix:
        """The upper triangle of ``K``, sorted. For a canonical CSR matrix (sorted, no duplicates) the entries
        it keeps are found once per sparsity and gathered after that: a tangent reassembled at every Newton
        iteration on one pattern then skips ``triu``'s conversions."""
        K = sp.csr_matrix(K)
        if not K.has_canonical_format:
            upper = sp.triu(K, format="csr")
            upper.sort_indices()
            return upper
        seen = self._pattern_seen
        if seen is None or not (np.array_equal(seen[0], K.indptr) and np.array_equal(seen[1], K.indices)):
            ids = sp.csr_matrix((np.arange(1, K.nnz + 1, dtype=float), K.indices, K.indptr), shape=K.shape)
            pattern = sp.triu(ids, format="csr")
            pattern.sort_indices()
            # Copies: a caller that later changes its arrays in place cannot make the cache lie.
            seen = self._pattern_seen = (K.indptr.copy(), K.indices.copy(), pattern.data.astype(np.int64) - 1,
                                         pattern.indices, pattern.indptr)
        return sp.csr_matrix((K.data[seen[2]], seen[3], seen[4]), shape=K.shape)

    @property
    def negative_eigenvalues(self) -> int:
        """The inertia's negative count of the last indefinite factorisation (0 for a Cholesky one)."""
        return 0 if self.definite else int(self._iparm[22])

    def _factorize(self, phase: int) -> None:
        ns = self._dofs.size
        buffer = np.zeros(max(ns * ns, 1))
        self._call(phase, np.zeros(1), buffer, nrhs=1)
        # PARDISO returns the Schur block row-major in increasing DOF order; put it in the caller's order.
        s_sorted = buffer[: ns * ns].reshape(ns, ns)
        self.schur = s_sorted[np.ix_(self._inverse, self._inverse)]
        self._schur_solve = None
        if ns:
            definite = self.definite
            kind = "positive definite" if definite else "regular"
            try:
                factor = la.cho_factor(s_sorted) if definite else la.lu_factor(s_sorted, check_finite=True)
            except (la.LinAlgError, ValueError) as exc:
                raise SolverError(f"the condensed contact stiffness is not {kind}: {exc}") from exc
            pivots = np.abs(np.diag(factor[0]))
            if not pivots.min() > 1e-13 * pivots.max():  # lu_factor only warns on an exactly singular block
                raise SolverError(f"the condensed contact stiffness is not {kind}: a pivot of {pivots.min():.1e}")
            if not definite and self._iparm[13]:
                logger.debug("PARDISO perturbed %d pivots of the indefinite factorisation", int(self._iparm[13]))
            self._schur_solve = functools.partial(la.cho_solve if definite else la.lu_solve, factor)

    def _call(self, phase: int, b: np.ndarray, x: np.ndarray, nrhs: int, in_place: bool = False) -> None:
        err = ctypes.c_int32(0)
        self._iparm[5] = 1 if in_place else 0
        i32 = ctypes.POINTER(ctypes.c_int32)
        f64 = ctypes.POINTER(ctypes.c_double)
        self._lib(
            self._pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
            ctypes.byref(ctypes.c_int32(1)),
            ctypes.byref(ctypes.c_int32(1)),
            ctypes.byref(ctypes.c_int32(2 if self.definite else -2)),  # real symmetric: positive definite / indefinite
            ctypes.byref(ctypes.c_int32(phase)),
            ctypes.byref(ctypes.c_int32(self._n)),
            self._upper.data.ctypes.data_as(f64),
            self._ia.ctypes.data_as(i32),
            self._ja.ctypes.data_as(i32),
            self._perm.ctypes.data_as(i32),
            ctypes.byref(ctypes.c_int32(nrhs)),
            self._iparm.ctypes.data_as(i32),
            ctypes.byref(ctypes.c_int32(0)),
            b.ctypes.data_as(f64),
            x.ctypes.data_as(f64),
            ctypes.byref(err),
        )
        if err.value != 0:
            hint = " (matrix not positive definite: is the phantom held by its support?)" if err.value == -4 and self.definite else ""
            raise SolverError(f"PARDISO phase {phase} failed with error {err.value}{hint}")

    def solve(self, b: np.ndarray) -> np.ndarray:
        vector = b.ndim == 1
        rhs = np.asfortranarray(b.reshape(self._n, -1), dtype=float).copy(order="F")
        x = np.zeros_like(rhs, order="F")
        k = rhs.shape[1]
        # Forward substitution on the interior, the dense Schur solve, then back substitution (in place).
        self._call(331, rhs, x, nrhs=k)
        if self._schur_solve is not None:
            x[self._sorted_dofs] = self._schur_solve(x[self._sorted_dofs])
        work = np.zeros_like(x, order="F")
        self._call(333, x, work, nrhs=k, in_place=True)
        return x[:, 0] if vector else np.ascontiguousarray(x)

    def solve_condensed(self, b: np.ndarray, correct) -> np.ndarray:  # noqa: ANN001 - a callable
        """``K^-1 (b + E c)`` in one forward and one back substitution, where the load ``c`` on the Schur DOFs
        (in the caller's order) is ``correct(x_s)``, a function of the Schur DOFs' part ``x_s`` of ``K^-1 b``:
        the contact forces that depend on the displacement the rest of the load gives the contact zone."""
        if self._schur_solve is None:
            raise ValueError("solve_condensed: this factorisation has no Schur DOFs")
        rhs = np.asfortranarray(b.reshape(self._n, 1), dtype=float).copy(order="F")
        x = np.zeros_like(rhs, order="F")
        self._call(331, rhs, x, nrhs=1)
        reduced = x[self._sorted_dofs, 0].copy()  # the Schur block's right-hand side
        solve = self._schur_solve
        x_s = solve(reduced)[self._inverse]
        extra = np.asarray(correct(x_s), dtype=float)[self._order]
        x[self._sorted_dofs, 0] = solve(reduced + extra)
        work = np.zeros_like(x, order="F")
        self._call(333, x, work, nrhs=1, in_place=True)
        return x[:, 0]

    def close(self) -> None:
        if self._pt.any():
            try:
                self._call(-1, np.zeros(1), np.zeros(1), nrhs=1)
            finally:
                self._pt[:] = 0

    def __del__(self) -> None:  # release MKL's memory even if the caller forgot
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass


class SuperLUSchur:
    """SciPy's SuperLU with the Schur complement from one solve per Schur DOF (the naive reference)."""

    def __init__(self, K: sp.csr_matrix, schur_dofs: np.ndarray) -> None:
        try:
            self._lu = spla.splu(K.tocsc())
        except RuntimeError as exc:
            raise SolverError(f"SuperLU factorisation failed: {exc}") from exc
        dofs = self._dofs = np.asarray(schur_dofs)
        e = np.zeros((K.shape[0], dofs.size))
        e[dofs, np.arange(dofs.size)] = 1.0
        compliance = self._lu.solve(e)[dofs]
        self.schur = la.inv(0.5 * (compliance + compliance.T))

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(b)

    def solve_condensed(self, b: np.ndarray, correct) -> np.ndarray:  # noqa: ANN001 - see PardisoSchur
        x = self._lu.solve(b)
        e = np.zeros_like(x)
        e[self._dofs] = correct(x[self._dofs])
        return x + self._lu.solve(e)

    def close(self) -> None:
        self._lu = None


def pardiso_available() -> bool:
    try:
        import pypardiso  # noqa: F401
    except (ImportError, OSError):
        return False
    return True


def factorize(K: sp.csr_matrix, schur_dofs: np.ndarray, solver: str = "pardiso", definite: bool = True) -> Factorization:
    """Factorise the symmetric ``K`` (SPD unless ``definite=False``) and condense it onto ``schur_dofs``."""
    if solver == "pardiso":
        if not pardiso_available():
            raise SolverError("solver 'pardiso' needs MKL (pypardiso), which is not installed here; use solver 'superlu'")
        return PardisoSchur(K, schur_dofs, definite)
    if solver == "superlu":
        return SuperLUSchur(K, schur_dofs)
    raise ValueError(f"solver: got {solver!r}; allowed: 'pardiso', 'superlu'")


def solve_spd(K: sp.csr_matrix, b: np.ndarray, solver: str | None = None) -> np.ndarray:
    """``K^-1 b`` for an SPD ``K`` in one call: PARDISO where MKL is present, else SuperLU."""
    solver = solver or ("pardiso" if pardiso_available() else "superlu")
    fact = factorize(sp.csr_matrix(K), np.zeros(0, dtype=np.int64), solver)
    try:
        return fact.solve(b)
    finally:
        fact.close()
