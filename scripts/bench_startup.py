"""How fast the command answers, beside ``python -c pass`` in the same run; and the NumPy prediction path
against the PyTorch one on the test campaigns.

    .venv/bin/python scripts/bench_startup.py [--repeats 7] [--out runs/reports/bench_startup.txt]

Each command runs ``--repeats`` times from an empty temporary directory with a temporary state home; the
median wall time is printed with its ratio to ``python -c pass``. The goals (issue 25): ``targetmotion
--help`` at most 0.5 s and ``targetmotion plan --json`` at most 1.0 s. Then every output of the shipped
champion's prediction (motion, components, force and all their intervals) on the committed test campaigns is
computed by NumPy and by PyTorch from the same weights; the largest relative difference is printed (goal:
at most 1e-5, float32 rounding; a value smaller than its output's RMS over the rows counts against the RMS).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "targetmotion --help": [str(BIN / "targetmotion"), "--help"],
    "targetmotion plan --json": [str(BIN / "targetmotion"), "plan", "--json"],
    "targetmotion predict --json": [str(BIN / "targetmotion"), "predict", "--json"],
}
GOALS_S = {"targetmotion --help": 0.5, "targetmotion plan --json": 1.0}
TEST_CAMPAIGNS = ("test_cube_full", "test_cube_partial", "test_hemisphere")
FLOOR = 1.0
OUTPUTS = ("motion_mm", "motion_lo_mm", "motion_hi_mm", "u_mm", "u_lo_mm", "u_hi_mm", "v_mm", "v_lo_mm", "v_hi_mm",
           "force_n", "force_lo_n", "force_hi_n")


def wall_times(cmd: list[str], repeats: int) -> list[float]:
    out = []
    with tempfile.TemporaryDirectory() as cwd, tempfile.TemporaryDirectory() as home:
        env = dict(os.environ, TARGETMOTION_HOME=home)
        for _ in range(repeats):
            tic = time.perf_counter()
            subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            out.append(time.perf_counter() - tic)
        left = os.listdir(cwd)
        if left:
            raise SystemExit(f"{' '.join(cmd)} wrote {left} into the working directory")
    return out


def numpy_against_torch() -> tuple[int, dict[str, float]]:
    """Rows compared and, per output, the largest ``|numpy - torch| / max(|torch|, FLOOR * rms)``: relative, except
    that a value smaller than the output's root mean square over the rows (the lateral motion of a centred
    target crosses zero) is measured against that RMS: float32 rounding is relative to the network's output
    scale, not to how close an output comes to zero."""
    from sampling.campaign import load_table
    from sampling.store import ResultStore
    from surrogate.network import torch_evaluated
    from surrogate.registry import load

    model = load("champion")
    reference = torch_evaluated(model)
    tables = [load_table(ResultStore(ROOT / "runs" / "campaigns" / name)) for name in TEST_CAMPAIGNS]
    import pandas as pd

    df = pd.concat(tables, ignore_index=True)
    df = df[df["indentation_mm"] > 0]
    cols = {c: df[c].to_numpy() for c in df.columns}
    a, b = model.predict_columns(cols, explain=False), reference.predict_columns(cols, explain=False)
    worst = {}
    for name in OUTPUTS:
        x, y = getattr(a, name), getattr(b, name)
        scale = np.maximum(np.abs(y), FLOOR * np.sqrt(np.mean(y**2)))
        worst[name] = float(np.max(np.abs(x - y) / scale))
    return len(df), worst


def main(repeats: int = 7, out: Path | None = None) -> dict:
    lines = [f"bench_startup: median wall time of {repeats} runs each, from an empty directory "
             f"({time.strftime('%Y-%m-%d %H:%M')})"]
    medians = {}
    for label, cmd in COMMANDS.items():
        medians[label] = statistics.median(wall_times(cmd, repeats))
    base = medians["python -c pass"]
    for label, t in medians.items():
        goal = GOALS_S.get(label)
        verdict = "" if goal is None else f"  goal <= {goal:g} s: {'met' if t <= goal else 'NOT met'}"
        lines.append(f"  {label:30s} {t:7.3f} s  {t / base:6.1f}x python -c pass{verdict}")
    rows, worst = numpy_against_torch()
    lines.append(f"NumPy against PyTorch prediction, shipped champion on {', '.join(TEST_CAMPAIGNS)} ({rows} rows), "
                 "largest relative difference per output (values below the output's RMS: relative to the RMS):")
    lines += [f"  {k:14s} {v:.2e}" for k, v in worst.items()]
    top = max(worst.values())
    lines.append(f"  all outputs   {top:.2e}  goal <= 1e-5: {'met' if top <= 1e-5 else 'NOT met'}")
    text = "\n".join(lines)
    print(text)
    if out is not None:
        from fem.io import atomic_write_text

        atomic_write_text(out, text + "\n")
    return {"medians_s": medians, "numpy_vs_torch": worst, "rows": rows}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="runs of each command (default 7)")
    ap.add_argument("--out", type=Path, help="also write the table here (e.g. runs/reports/bench_startup.txt)")
    args = ap.parse_args()
    main(args.repeats, args.out)
