"""Benchmark of a saved surrogate against one FE run, measured in one process (issue 5's speed goals).

    .venv/bin/python scripts/bench_surrogate.py [--model surrogate/champion] [--calls 2000] [--batch 10000]
                                                [--threads 1] [--fe-s SECONDS] [--profile] [--seed 0]

Trains nothing. Loads the model with ``Surrogate.load`` and measures

- single query: ``Surrogate.predict(PhantomParams(), 6.0)``, ``--calls`` calls after a warm-up, each timed
  on its own (p50, p99, mean in ms); goal p99 <= 1 ms;
- batch: ``--batch`` random Table I queries (``sampling.space.table_i`` for the baseline cube, uniform on its
  unit cube, depths uniform in 0.3-6 mm) through ``Surrogate.predict_columns``, median of 5 (ms);
  goal <= 50 ms for 10^4;
- one FE run of the baseline cube, ``fem.model.simulate(PhantomParams())`` (wall s, once), and the speedup
  FE time / single-query p50; goal >= 10^4. ``--fe-s`` gives the FE time instead of measuring it (then the
  JSON says ``fe_measured: false``; the issue asks for ratios measured in one run, so use it only to try
  the script out).

``--profile`` adds a cProfile of the single-query path (the top functions by own time). Prints a summary
and one JSON line. Times are machine- and load-dependent; the NumPy forward pass runs with ``--threads`` BLAS threads.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import statistics
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from fem.params import PhantomParams
from sampling.space import table_i
from surrogate.model import ModelFileError, Surrogate

GOALS = {"single_p99_ms": 1.0, "batch_1e4_ms": 50.0, "speedup": 1e4}
DEPTH_MM = 6.0
DEPTH_RANGE_MM = (0.3, 6.0)
WARMUP = 200


def single_query_ms(model: Surrogate, calls: int) -> np.ndarray:
    """Wall time of each of ``calls`` one-phantom, one-depth predictions (after a warm-up), in ms."""
    params = PhantomParams()
    for _ in range(WARMUP):
        model.predict(params, DEPTH_MM)
    out = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        tic = clock()
        model.predict(params, DEPTH_MM)
        out[i] = clock() - tic
    return out * 1e-6


def table_i_columns(n: int, seed: int) -> dict[str, np.ndarray]:
    """``n`` random Table I queries of the baseline cube as ``predict_columns`` input."""
    space = table_i("cube", "full")
    rng = np.random.default_rng(seed)
    values = space.from_unit(rng.uniform(size=(n, space.d)))
    base = space.base
    cols: dict[str, np.ndarray] = {f: np.full(n, getattr(base, f)) for f in PhantomParams.__dataclass_fields__}
    for j, name in enumerate(space.names):
        cols[name] = values[:, j]
    cols["indentation_mm"] = rng.uniform(*DEPTH_RANGE_MM, size=n)
    return cols


def batch_ms(model: Surrogate, n: int, seed: int, repeats: int = 5) -> tuple[float, list[float], int]:
    """Median wall time (ms) of ``predict_columns`` on ``n`` random Table I queries, the repeats, and how
    many of the queries the model flags as extrapolating."""
    cols = table_i_columns(n, seed)
    pred = model.predict_columns(cols)  # warm-up
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        model.predict_columns(cols)
        times.append(1e3 * (time.perf_counter() - tic))
    return statistics.median(times), times, int(pred.extrapolating.sum())


def fe_seconds() -> float:
    """Wall time of one FE run of the baseline cube."""
    from fem.model import simulate  # imported here: the FE stack is only needed for this measurement

    tic = time.perf_counter()
    simulate(PhantomParams())
    return time.perf_counter() - tic


def profile_single(model: Surrogate, calls: int = 2000, top: int = 15) -> str:
    """cProfile of ``calls`` single queries: the ``top`` functions by own time, as text."""
    params = PhantomParams()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(calls):
        model.predict(params, DEPTH_MM)
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return buf.getvalue()


def main(model_dir: str | Path = "surrogate/champion", calls: int = 2000, batch: int = 10_000, threads: int = 1,
         fe_s: float | None = None, profile: bool = False, seed: int = 0) -> dict:
    """Run the benchmark; return its numbers (``profile`` text under ``"profile"`` when asked)."""
    threadpool_limits(threads)
    tic = time.perf_counter()
    model = Surrogate.load(model_dir)
    load_s = time.perf_counter() - tic
    single = single_query_ms(model, calls)
    batch_med, batch_all, n_extrap = batch_ms(model, batch, seed)
    measured = fe_s is None
    fe = fe_seconds() if measured else float(fe_s)
    p50, p99 = (float(np.percentile(single, q)) for q in (50, 99))
    out = {
        "model": str(model_dir),
        "members": model.weights.members,
        "blas_threads": threads,
        "load_s": load_s,
        "single_calls": calls,
        "single_p50_ms": p50,
        "single_p99_ms": p99,
        "single_mean_ms": float(single.mean()),
        "batch_n": batch,
        "batch_ms": batch_med,
        "batch_ms_repeats": batch_all,
        "batch_us_per_query": 1e3 * batch_med / batch,
        "batch_extrapolating": n_extrap,
        "fe_s": fe,
        "fe_measured": measured,
        "speedup": fe / (1e-3 * p50),
    }
    # The batch goal is stated for 10^4 queries; scale linearly when another size was asked for.
    batch_1e4 = batch_med * 1e4 / batch
    out["pass"] = {
        "single_p99": p99 <= GOALS["single_p99_ms"],
        "batch_1e4": batch_1e4 <= GOALS["batch_1e4_ms"],
        "speedup": out["speedup"] >= GOALS["speedup"],
    }
    if profile:
        out["profile"] = profile_single(model, calls)
    return out


def _summary(r: dict) -> str:
    ok = {True: "ok", False: "MISSED"}
    p = r["pass"]
    lines = [
        f"model {r['model']}: {r['members']} members, loaded in {r['load_s'] * 1e3:.0f} ms, BLAS threads {r['blas_threads']}",
        f"single query ({r['single_calls']} calls): p50 {r['single_p50_ms']:.3f} ms, p99 {r['single_p99_ms']:.3f} ms, "
        f"mean {r['single_mean_ms']:.3f} ms   goal p99 <= {GOALS['single_p99_ms']:g} ms: {ok[p['single_p99']]}",
        f"batch of {r['batch_n']:,} Table I queries: {r['batch_ms']:.1f} ms (median of {len(r['batch_ms_repeats'])}; "
        f"{r['batch_us_per_query']:.2f} us/query; {r['batch_extrapolating']} flagged extrapolating)   "
        f"goal 10^4 <= {GOALS['batch_1e4_ms']:g} ms: {ok[p['batch_1e4']]}",
        f"FE run of the baseline cube: {r['fe_s']:.2f} s" + ("" if r["fe_measured"] else " (given with --fe-s, not measured)"),
        f"speedup FE / single-query p50: {r['speedup']:.3g} x   goal >= {GOALS['speedup']:.0e}: {ok[p['speedup']]}",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="surrogate/champion", help="saved surrogate directory")
    ap.add_argument("--calls", type=int, default=2000, help="timed single queries")
    ap.add_argument("--batch", type=int, default=10_000, help="queries in the batch")
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    ap.add_argument("--fe-s", type=float, default=None, help="FE wall time to use instead of measuring one run")
    ap.add_argument("--profile", action="store_true", help="cProfile the single-query path")
    ap.add_argument("--seed", type=int, default=0, help="seed of the batch queries")
    a = ap.parse_args()
    for name in ("calls", "batch", "threads"):
        if getattr(a, name) < 1:
            ap.error(f"--{name}: got {getattr(a, name)}; allowed: an integer >= 1")
    try:
        r = main(a.model, a.calls, a.batch, a.threads, a.fe_s, a.profile, a.seed)
    except ModelFileError as exc:
        raise SystemExit(f"bench_surrogate: {exc}") from None
    print(_summary(r))
    if "profile" in r:
        print("\nsingle-query profile (by own time):\n" + r.pop("profile"))
    print(json.dumps(r))
