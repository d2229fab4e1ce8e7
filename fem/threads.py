"""OpenBLAS held to one thread during an FE run, MKL left free.

An FE run alternates MKL PARDISO (the factorisations, on both cores; the Schur-split substitutions) with
numpy's and SciPy's own OpenBLAS (the dense contact solves, the mixing, the batched products of the internal
force), each with its own thread pool. On two cores OpenBLAS's threads get in MKL's way: held to one thread
during the run, a large-deformation substitution on the production cube took 50 ms against 70 ms with the sharp
rim and 47 against 54 ms with the rounded one, the runs 0.72 and 0.92 of the time, the linear run 1.00
(``python scripts/bench_fem.py --openblas`` -> runs/reports/bench_fem_openblas.txt; the machine's load moves the
ratios). The results are the same to 1e-14. The campaign's workers are single-threaded throughout already
(``sampling.executors``).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

OPENBLAS_THREADS: int | None = 1
"""OpenBLAS's threads during a run; ``None`` leaves them as they are."""


@functools.lru_cache(maxsize=1)
def _controller():  # noqa: ANN202 - a threadpoolctl.ThreadpoolController
    """The process's BLAS and OpenMP libraries, found once (numpy's and SciPy's OpenBLAS are loaded by then)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@contextlib.contextmanager
def fe_threads() -> Iterator[None]:
    """Within: OpenBLAS at ``OPENBLAS_THREADS`` (restored after), MKL's threads as they were."""
    if OPENBLAS_THREADS is None:
        yield
        return
    with _controller().select(internal_api="openblas").limit(limits=OPENBLAS_THREADS):
        yield
