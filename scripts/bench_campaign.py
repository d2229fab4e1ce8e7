"""Campaign throughput on a Dask LocalCluster: 2 workers against 1, same points, same process.

    .venv/bin/python scripts/bench_campaign.py [--n 8] [--refinement 1.0]

Runs the same ``n`` LHS points of the Table I space (production mesh by default) into two scratch stores,
first on one single-threaded worker, then on two, and prints the runs per second of each and their ratio
(the goal on a 2-core machine is >= 1.8); then the same with the local process pool, and how much slower a
single run gets when two run at once (memory bandwidth and caches are shared). Run it on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from sampling.campaign import run_points
from sampling.designs import lhs_design
from sampling.executors import make_executor
from sampling.space import table_i
from sampling.store import ResultStore


def main(n: int = 8, refinement: float = 1.0) -> dict:
    space = table_i()
    space = space.with_config(space.config.replaced(mesh_refinement=refinement))
    points = lhs_design(space, n, seed=42).points()
    out = {"n": n, "refinement": refinement}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("dask", "process"):
            for workers in (1, 2):
                ex = make_executor(kind, workers=workers)
                try:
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
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--refinement", type=float, default=1.0)
    a = ap.parse_args()
    r = main(a.n, a.refinement)
    print(f"Dask: 1 worker {r['runs_per_s_1']:.3f} runs/s; 2 workers {r['runs_per_s_2']:.3f} runs/s; ratio {r['throughput_ratio_2_over_1']:.2f}")
    print(f"process pool: ratio {r['throughput_ratio_2_over_1_process']:.2f}; one run takes {r['run_slowdown_2_workers']:.2f}x as long "
          "when two run at once (the machine's contention, which no executor removes)")
    print(json.dumps(r))
