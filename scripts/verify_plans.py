"""The planner verified by full FE, not by the surrogate (issue 6): planned against naive aiming.

    .venv/bin/python scripts/verify_plans.py [--model champion] [--n 24] [--seed 7]
                                             [--indentation-mm 6] [--out runs/reports/plan_verification]

Configurations with asymmetric target motion are drawn from the Table I space (maximin LHS, ``--seed``):
partial support centred and misaligned, the hemisphere centred and misaligned, and the fully supported
cube misaligned. For each, the champion plans (``Planner.plan``); then the FE model simulates

- naive aiming: the phantom as given (needle on the planned entry point, advanced to the planned depth):
  miss = distance between the tip (0, d) and the displaced target (o + u, d + v);
- the plan: the misalignment the proposed shift leaves, ``o - s``, advanced to the plan's insertion depth:
  miss = distance between (0, d + correction) and (o - s + u, d + v), in the shifted needle's frame.

Both are runs of one resumable campaign (``runs/campaigns/plan_verification``). Writes ``table.csv``,
``summary.json`` and ``misses.png``; the goal is a median miss reduction of at least 80 %.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fem.io import atomic_write_text
from fem.params import ModelConfig, PhantomParams
from sampling.campaign import run_points
from sampling.designs import lhs_design
from sampling.executors import make_executor
from sampling.space import table_i
from sampling.store import ResultStore, run_key
from planner.planning import Planner

# (label, geometry, support, offset range or None for centred, share of the configurations)
GROUPS = (
    ("partial, centred", "cube", "partial", None, 5),
    ("partial, misaligned", "cube", "partial", (1.0, 4.0), 5),
    ("hemisphere, centred", "hemisphere", "full", None, 4),
    ("hemisphere, misaligned", "hemisphere", "full", (1.0, 4.0), 4),
    ("cube, misaligned", "cube", "full", (1.0, 4.0), 6),
)


def configurations(n: int, seed: int) -> list[tuple[str, PhantomParams]]:
    total = sum(g[-1] for g in GROUPS)
    out = []
    for k, (label, geometry, support, offsets, share) in enumerate(GROUPS):
        m = max(1, round(n * share / total))
        space = table_i(geometry, support)
        design = lhs_design(space, m, seed=seed + k)
        for (p, _), u in zip(design.points(), design.unit):
            o = 0.0 if offsets is None else offsets[0] + (offsets[1] - offsets[0]) * float(u[space.names.index("offset_mm")])
            out.append((label, p.replaced(offset_mm=round(o, 6))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="champion", help="'champion' (shipped) or a model directory")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--indentation-mm", type=float, default=6.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(Path("runs") / "reports" / "plan_verification"))
    args = ap.parse_args()
    planner = Planner.load(args.model)
    config = ModelConfig(indentation_mm=args.indentation_mm)
    rows, points = [], []
    for label, p in configurations(args.n, args.seed):
        plan = planner.plan(p, args.indentation_mm, tolerance_mm=100.0)  # verify the aim itself; status reported
        aimed = p.replaced(offset_mm=round(p.offset_mm - plan.entry_shift_mm, 9))
        rows.append({"group": label, "params": p, "aimed": aimed, "plan": plan})
        points += [(p, config), (aimed, config)]
    store = ResultStore(Path("runs") / "campaigns" / "plan_verification")
    manifest = {"design": "plan_verification", "seed": args.seed, "space": None, "config": config.to_dict(),
                "model": args.model}
    executor = make_executor("process", args.workers)
    try:
        run_points(store, points, manifest, executor, progress=True)
    finally:
        executor.close()
    table = store.table()
    ok = table[table["status"] == "ok"]

    def at_depth(p: PhantomParams) -> tuple[float, float]:
        g = ok[ok["key"] == run_key(p, config)].sort_values("indentation_mm")
        if g.empty:
            return float("nan"), float("nan")
        d = args.indentation_mm
        return (float(np.interp(d, g["indentation_mm"], g["target_u_mm"])), float(np.interp(d, g["indentation_mm"], g["target_v_mm"])))

    out = []
    for r in rows:
        p, aimed, plan = r["params"], r["aimed"], r["plan"]
        un, vn = at_depth(p)
        ua, va = at_depth(aimed)
        naive = float(np.hypot(p.offset_mm + un, vn))
        planned = float(np.hypot(aimed.offset_mm + ua, va - plan.depth_correction_mm))
        out.append({
            "group": r["group"], "geometry": p.geometry, "support": p.support, "offset_mm": p.offset_mm,
            "skin_modulus_mpa": p.skin_modulus_mpa, "skin_thickness_mm": p.skin_thickness_mm,
            "target_modulus_mpa": p.target_modulus_mpa, "target_depth_mm": p.target_depth_mm,
            "target_diameter_mm": p.target_diameter_mm, "status": plan.status, "extrapolating": plan.extrapolating,
            "entry_shift_mm": plan.entry_shift_mm, "depth_correction_mm": plan.depth_correction_mm,
            "predicted_residual_mm": plan.residual_miss_mm, "predicted_bound_mm": plan.residual_miss_hi_mm,
            "predicted_naive_mm": plan.naive_miss_mm, "fe_naive_miss_mm": naive, "fe_plan_miss_mm": planned,
            "reduction": 1.0 - planned / naive,
        })
    df = pd.DataFrame(out)
    outdir = Path(args.out)
    atomic_write_text(outdir / "table.csv", df.to_csv(index=False))
    centred = df["offset_mm"] == 0.0
    summary = {
        "configurations": int(len(df)), "fe_failures": int(df["fe_plan_miss_mm"].isna().sum() + df["fe_naive_miss_mm"].isna().sum()),
        "median_naive_miss_mm": float(df["fe_naive_miss_mm"].median()), "median_plan_miss_mm": float(df["fe_plan_miss_mm"].median()),
        "median_miss_reduction": float(1.0 - df["fe_plan_miss_mm"].median() / df["fe_naive_miss_mm"].median()),
        "median_per_config_reduction": float(df["reduction"].median()),
        "centred_median_miss_reduction": float(1.0 - df.loc[centred, "fe_plan_miss_mm"].median() / df.loc[centred, "fe_naive_miss_mm"].median()),
        "max_plan_miss_mm": float(df["fe_plan_miss_mm"].max()),
        "plan_miss_within_bound": float((df["fe_plan_miss_mm"] <= df["predicted_bound_mm"]).mean()),
        "refused": int((df["status"] != "ok").sum()), "model": args.model, "indentation_mm": args.indentation_mm,
        "per_group": {g: {"n": int(len(s)), "median_naive_mm": float(s["fe_naive_miss_mm"].median()),
                          "median_plan_mm": float(s["fe_plan_miss_mm"].median())} for g, s in df.groupby("group")},
    }
    atomic_write_text(outdir / "summary.json", json.dumps(summary, indent=1))

    fig = Figure(figsize=(11, 3.8))
    ax = fig.add_subplot(1, 2, 1)
    x = np.arange(len(df))
    ax.bar(x - 0.2, df["fe_naive_miss_mm"], 0.4, label="naive aiming")
    ax.bar(x + 0.2, df["fe_plan_miss_mm"], 0.4, label="planned offset")
    ax.set_xticks(x, [g.replace(", ", "\n") for g in df["group"]], fontsize=5, rotation=90)
    ax.set_ylabel("miss distance in FE (mm)")
    ax.legend(frameon=False)
    ax = fig.add_subplot(1, 2, 2)
    for g, s in df.groupby("group"):
        ax.scatter(s["predicted_bound_mm"], s["fe_plan_miss_mm"], label=g, s=18)
    lim = max(df["predicted_bound_mm"].max(), df["fe_plan_miss_mm"].max()) * 1.1
    ax.plot([0, lim], [0, lim], "k--", lw=0.7)
    ax.set_xlabel("planner's residual-miss bound (mm)")
    ax.set_ylabel("FE miss with the plan (mm)")
    ax.legend(fontsize="x-small", frameon=False)
    fig.tight_layout()
    fig.savefig(outdir / "misses.png", dpi=130)
    print(df[["group", "offset_mm", "status", "entry_shift_mm", "depth_correction_mm", "fe_naive_miss_mm", "fe_plan_miss_mm"]]
          .to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
