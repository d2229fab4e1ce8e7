"""OpenBLAS held to one thread during an FE run, MKL left free.

An FE run alternates MKL PARDISO (the factorisations, on both cores; the Schur-split substitutions) with
numpy's and SciPy's own OpenBLAS (the dense contact solves, the mixing, the batched products of the internal
force), each with its own thread pool. On two cores OpenBLAS's threads get in MKL's way: held to one thread
during the run, the production cube's large-deformation run took 0.72 and 0.88 of the time with the sharp rim
(in two runs of the benchmark; a substitution 50 against 70 ms, 41 against 58 ms), 0.92 and 0.95 with the
rounded one, the linear run 1.00 and 0.97 (``python scripts/bench_fem.py --openblas`` ->
runs/reports/bench_fem_openblas.txt, on this project's two-core machines; their load moves the ratios). The
results are the same to 1e-14.

OpenBLAS's pool is process-wide (its pthreads layer), so runs in several threads of one process share the hold:
it is set when the first run starts and restored when the last one ends (a count under a lock). The campaign's
process pool and local Dask workers are single-threaded throughout already (``sampling.executors``).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

OPENBLAS_THREADS: int | None = 1
"""OpenBLAS's threads during a run; ``None`` leaves them as they are."""

_lock = threading.Lock()
_holders = 0
_limiter = None  # threadpoolctl's limiter while any run holds OpenBLAS


def _restore(limiter) -> None:  # noqa: ANN001 - a threadpoolctl limiter
    """Put OpenBLAS back, from whichever thread ends the last run (threadpoolctl ignores OpenBLAS calls from a
    thread other than the one that set it, unless that thread's claim is cleared)."""
    from threadpoolctl import OpenBLASController

    OpenBLASController.clear_controlling_thread(force=True)
    try:
        limiter.restore_original_limits()
    finally:
        OpenBLASController.clear_controlling_thread(force=True)


@contextlib.contextmanager
def fe_threads() -> Iterator[None]:
    """Within: OpenBLAS at ``OPENBLAS_THREADS`` (restored after the last concurrent run), MKL's threads as they
    were. The libraries are looked up at each first entry, so an OpenBLAS loaded since is held too."""
    global _holders, _limiter
    if OPENBLAS_THREADS is None:
        yield
        return
    from threadpoolctl import OpenBLASController, ThreadpoolController

    with _lock:
        if _holders == 0:
            OpenBLASController.clear_controlling_thread(force=True)
            _limiter = ThreadpoolController().select(internal_api="openblas").limit(limits=OPENBLAS_THREADS)
        _holders += 1
    try:
        yield
    finally:
        with _lock:
            _holders -= 1
            if _holders == 0:
                limiter, _limiter = _limiter, None
                _restore(limiter)
