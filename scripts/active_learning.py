"""Active learning against random sampling on a fresh small campaign (issue 5), with everything tracked.

    .venv/bin/python scripts/active_learning.py [--base 64] [--batch 32] [--rounds 2] [--seeds 0 1 2 3 4]
                                                [--rule covering|peak] [--tag al4]
                                                [--test test_cube_full] [--out runs/reports/active_learning]

Both arms start from the same fresh scrambled-Sobol' campaign of the baseline cube (``al_base``, seed 21,
never used elsewhere) and add ``--batch`` FE runs per round:

- active: ``targetmotion campaign refine --model M --n BATCH --rule RULE`` (the command itself, in this
  process): the points where the current model's ensemble disagrees most; it runs them and retrains;
- random: a maximin Latin hypercube of the same size per round (``al_random_r<k>``, seeds 31, 32, ...), a
  stronger baseline than plain uniform sampling.

Every dataset of both arms is then trained with each of ``--seeds`` (same configuration) and evaluated on
the test campaign, which neither arm saw; the table reports each seed and the figure the mean with the
range over seeds. All FE runs are campaigns (resumable: rerun the script and it continues), every training is
an MLflow run (purpose ``active-learning``) and none is promoted to champion.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import subprocess
import sys
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from fem.io import atomic_write_text
from planner.cli import main as cli
from surrogate.pipeline import load_tables, train_evaluate_log
from surrogate.train import TrainConfig

ROOT = Path("runs") / "campaigns"
MODELS = Path("runs") / "models" / "active_learning"
TM = [sys.executable, "-m", "planner.cli"]


def campaign(name: str, design: str, n: int, seed: int) -> None:
    subprocess.run([*TM, "campaign", "run", "--design", design, "--n", str(n), "--seed", str(seed), "--name", name,
                    "--executor", "process", "--workers", "2", "--json"], check=True, stdout=subprocess.DEVNULL)


def fit(campaigns: list[str], test: str, seed: int, out: Path, cfg: TrainConfig) -> dict:
    r = train_evaluate_log(load_tables(campaigns, ROOT), load_tables([test], ROOT), dataclasses.replace(cfg, seed=seed),
                           out, promote=False, tags={"purpose": "active-learning", "datasets": ",".join(campaigns)})
    return r["metrics"]["overall"] | {"runs": r["n_runs"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", type=int, default=64)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--rule", choices=("covering", "peak"), default="covering", help="refine's batch rule")
    ap.add_argument("--test", default="test_cube_full")
    ap.add_argument("--out", default=str(Path("runs") / "reports" / "active_learning"))
    ap.add_argument("--tag", default="al4", help="prefix of the refinement campaigns (a new selection rule gets a new tag; "
                    "committed: al2 = peak, al4 = covering)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    cfg = TrainConfig(members=5, width=64, depth=3, threads=2)

    campaign("al_base", "sobol", args.base, 21)
    arms = {"active": [["al_base"]], "random": [["al_base"]]}
    model = MODELS / "m0"
    if not (model / "model" / "surrogate.json").exists():
        fit(["al_base"], args.test, 0, model, cfg)
    for k in range(1, args.rounds + 1):
        name = f"{args.tag}_refine_r{k}"
        refined = MODELS / f"{args.tag}_active_r{k}"
        bases = [x for c in arms["active"][-1] for x in ("--campaign", c)]
        rc = cli(["campaign", "refine", "--model", str(model / "model"), "--n", str(args.batch), "--name", name,
                  *bases, "--test-campaign", args.test, "--rule", args.rule,
                  "--no-promote", "--out", str(refined), "--json"])
        if rc != 0:
            raise SystemExit(f"campaign refine failed with exit code {rc}")
        arms["active"].append(arms["active"][-1] + [name])
        model = refined
        campaign(f"al_random_r{k}", "lhs", args.batch, 30 + k)
        arms["random"].append(arms["random"][-1] + [f"al_random_r{k}"])

    rows = []
    for arm, datasets in arms.items():
        for k, names in enumerate(datasets):
            if arm == "random" and k == 0:
                continue  # the same dataset as the active arm's round 0
            for seed in args.seeds:
                m = fit(names, args.test, seed, MODELS / f"{args.tag}_{arm}_r{k}_s{seed}", cfg)
                rows.append({"arm": arm if k else "both", "round": k, "seed": seed, "datasets": "+".join(names), **m})
                print(json.dumps(rows[-1]), flush=True)
    df = pd.DataFrame(rows)
    out = Path(args.out)
    atomic_write_text(out / "results.csv", df.to_csv(index=False))

    fig = Figure(figsize=(10, 3.4))
    for j, metric in enumerate(("median_rel_error", "p95_rel_error", "max_rel_error")):
        ax = fig.add_subplot(1, 3, j + 1)
        for arm, colour in (("active", "C0"), ("random", "C1")):
            sel = df[(df["arm"] == arm) | (df["arm"] == "both")]
            g = sel.groupby("runs")[metric]
            mean, lo, hi = 100 * g.mean(), 100 * g.min(), 100 * g.max()
            ax.errorbar(mean.index, mean, yerr=[mean - lo, hi - mean], marker="o", capsize=3, color=colour, label=arm)
        ax.set_xlabel("FE runs in the training set")
        ax.set_ylabel(f"{metric.replace('_rel_error', '')} relative error (%)")
        ax.grid(True, alpha=0.3)
    fig.axes[0].legend(frameon=False)
    fig.suptitle(f"Test error on {args.test} (mean and range over {len(args.seeds)} training seeds)", fontsize="medium")
    fig.tight_layout()
    fig.savefig(out / "active_learning.png", dpi=120)

    summary = df.groupby(["arm", "runs"])[["median_rel_error", "p95_rel_error", "max_rel_error", "coverage_90"]].agg(["mean", "std"])
    summary.columns = [f"{m} {a} (%)" for m, a in summary.columns]
    text = ["# Active learning against random sampling", "", f"Rule {args.rule!r} (campaigns {args.tag}_refine_r*); test campaign "
            f"{args.test}; mean over training seeds {args.seeds}. Command: `.venv/bin/python scripts/active_learning.py "
            f"--rule {args.rule} --tag {args.tag} --seeds {' '.join(map(str, args.seeds))}`.", "",
            (100 * summary).round(3).to_markdown(), ""]
    atomic_write_text(out / "summary.md", "\n".join(text))
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
