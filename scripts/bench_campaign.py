"""Campaign throughput on a Dask LocalCluster: 2 workers against 1, same points, same process.

    .venv/bin/python scripts/bench_campaign.py [--n 16] [--refinement 1.0]

Runs the same ``n`` LHS points of the Table I space (production mesh by default) into two scratch stores,
first on one single-threaded worker, then on two, and prints the runs per second of each and their ratio
(the goal on a 2-core machine is >= 1.8); then the same with the local process pool. Each executor's
workers are warmed up first (imports, gmsh, MKL: one coarse run each, not timed), as they are after the
first minute of a real campaign. Last, the machine's own ceiling: two bare Python processes running FE
runs side by side, no executor at all, against one alone; ``2 / slowdown`` bounds any executor's ratio.
Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sampling.campaign import run_points
from sampling.designs import lhs_design
from sampling.executors import make_executor
from sampling.space import table_i
from sampling.store import ResultStore


_BARE = """
import os, sys, time
os.environ.update({"MKL_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
from fem.model import simulate
from fem.params import ModelConfig, PhantomParams
config = ModelConfig(mesh_refinement=float(sys.argv[2]))
simulate(PhantomParams(), config.replaced(mesh_refinement=0.3))
times = []
for i in range(int(sys.argv[1])):
    tic = time.perf_counter()
    simulate(PhantomParams(offset_mm=0.3 * i), config)
    times.append(time.perf_counter() - tic)
print(sum(times) / len(times))
"""


def bare_slowdown(runs: int, refinement: float) -> float:
    """Mean FE run time with two bare processes side by side over one alone (no executor involved)."""
    cmd = [sys.executable, "-c", _BARE, str(runs), str(refinement)]
    alone = float(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    pair = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) for _ in range(2)]
    together = [float(p.communicate()[0]) for p in pair]
    return sum(together) / 2 / alone


def warm_up(executor, workers: int, space) -> None:  # noqa: ANN001
    """One coarse, untimed run per worker (idle workers take one task each)."""
    coarse = space.with_config(space.config.replaced(mesh_refinement=0.3))
    points = lhs_design(coarse, workers, seed=7).points()
    with tempfile.TemporaryDirectory() as tmp:
        run_points(ResultStore(Path(tmp) / "warm"), points, {"design": "warm-up"}, executor)


def main(n: int = 16, refinement: float = 1.0) -> dict:
    space = table_i()
    space = space.with_config(space.config.replaced(mesh_refinement=refinement))
    points = lhs_design(space, n, seed=42).points()
    out = {"n": n, "refinement": refinement}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("dask", "process"):
            for workers in (1, 2):
                ex = make_executor(kind, workers=workers)
                try:
                    warm_up(ex, workers, space)
                    tic = time.perf_counter()
                    summary = run_points(ResultStore(Path(tmp) / f"{kind}{workers}"), points, {"design": "lhs"}, ex)
                    wall = time.perf_counter() - tic
                finally:
                    ex.close()
                suffix = "" if kind == "dask" else "_process"
                out[f"runs_per_s_{workers}{suffix}"] = n / wall
                out[f"mean_run_s_{workers}{suffix}"] = summary.mean_run_s
    out["throughput_ratio_2_over_1"] = out["runs_per_s_2"] / out["runs_per_s_1"]
    out["throughput_ratio_2_over_1_process"] = out["runs_per_s_2_process"] / out["runs_per_s_1_process"]
    # How much slower one run gets when two run at once: the machine's share of the shortfall, not the executor's.
    out["run_slowdown_2_workers"] = out["mean_run_s_2"] / out["mean_run_s_1"]
    out["run_slowdown_2_workers_process"] = out["mean_run_s_2_process"] / out["mean_run_s_1_process"]
    out["run_slowdown_2_bare_processes"] = bare_slowdown(max(4, n // 4), refinement)
    out["ceiling_ratio"] = 2.0 / out["run_slowdown_2_bare_processes"]
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--refinement", type=float, default=1.0)
    a = ap.parse_args()
    r = main(a.n, a.refinement)
    print(f"Dask: 1 worker {r['runs_per_s_1']:.3f} runs/s; 2 workers {r['runs_per_s_2']:.3f} runs/s; ratio {r['throughput_ratio_2_over_1']:.2f}")
    print(f"process pool: ratio {r['throughput_ratio_2_over_1_process']:.2f}")
    print(f"one run takes {r['run_slowdown_2_workers']:.2f}x as long on two Dask workers, {r['run_slowdown_2_workers_process']:.2f}x "
          f"in the pool, {r['run_slowdown_2_bare_processes']:.2f}x in two bare processes (the machine's ceiling: ratio {r['ceiling_ratio']:.2f})")
    print(json.dumps(r))
