"""The planner verified by full FE with the needle where the plan puts it (issues 6 and 28).

    .venv/bin/python scripts/verify_plans.py [--model champion] [--n 24] [--seed 7]
                                             [--indentation-mm 6] [--out runs/reports/plan_verification_needle]

Configurations with asymmetric target motion are drawn from the Table I space (maximin LHS, ``--seed``):
partial support centred and misaligned, the hemisphere centred and misaligned, and the fully supported
cube misaligned. For each, the champion plans (``Planner.plan``, tolerance lifted so that every plan states
an aim); then the FE model simulates, with the phantom fixed and the indentor moved (``entry_mm``):

- naive aiming: the needle enters straight above the target (``entry_mm = o``) and advances to the planned
  depth ``d``: miss = distance between the tip (o, d) and the displaced target (o + u, d + v);
- the plan: the needle enters at the plan's entry ``e`` and advances to its insertion depth ``d + c``:
  miss = distance between (e, d + c) and (o + u, d + v); the target's final depth error is ``v - c``.

Both are runs of one resumable campaign (``runs/campaigns/plan_verification_needle``). Writes ``table.csv``,
``summary.json`` and ``misses.png``. Goals (issue 28): median lateral miss <= 0.05 mm, max <= 0.2 mm, final
depth within 0.05 mm, the stated 90 % bound at least the FE miss in >= 90 % of the configurations.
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
    ap.add_argument("--out", default=str(Path("runs") / "reports" / "plan_verification_needle"))
    args = ap.parse_args()
    planner = Planner.load(args.model)
    config = ModelConfig(indentation_mm=args.indentation_mm)
    rows, points = [], []
    for label, p in configurations(args.n, args.seed):
        plan = planner.plan(p, args.indentation_mm, tolerance_mm=100.0)  # verify the aim itself; status reported
        naive = p.replaced(entry_mm=p.offset_mm)
        aimed = None if plan.entry_shift_mm is None else p.replaced(entry_mm=round(p.offset_mm + plan.entry_shift_mm, 9))
        rows.append({"group": label, "params": p, "naive": naive, "aimed": aimed, "plan": plan})
        points += [(naive, config)] + ([] if aimed is None else [(aimed, config)])
    store = ResultStore(Path("runs") / "campaigns" / "plan_verification_needle")
    manifest = {"design": "plan_verification", "seed": args.seed, "space": None, "config": config.to_dict(),
                "model": args.model}
    executor = make_executor("process", args.workers)
    try:
        run_points(store, points, manifest, executor, progress=True)
    finally:
        executor.close()
    table = store.table()
    ok = table[table["status"] == "ok"]

    def at_depth(p: PhantomParams | None) -> tuple[float, float]:
        g = ok[ok["key"] == run_key(p, config)].sort_values("indentation_mm") if p is not None else ok.iloc[:0]
        if g.empty:
            return float("nan"), float("nan")
        d = args.indentation_mm
        return (float(np.interp(d, g["indentation_mm"], g["target_u_mm"])), float(np.interp(d, g["indentation_mm"], g["target_v_mm"])))

    out = []
    for r in rows:
        p, aimed, plan = r["params"], r["aimed"], r["plan"]
        un, vn = at_depth(r["naive"])
        ua, va = at_depth(aimed)
        naive = float(np.hypot(un, vn))
        lateral = p.offset_mm + ua - (aimed.entry_mm if aimed is not None else np.nan)
        depth_error = va - (plan.depth_correction_mm if plan.depth_correction_mm is not None else np.nan)
        planned = float(np.hypot(lateral, depth_error))
        out.append({
            "group": r["group"], "geometry": p.geometry, "support": p.support, "offset_mm": p.offset_mm,
            "skin_modulus_mpa": p.skin_modulus_mpa, "skin_thickness_mm": p.skin_thickness_mm,
            "target_modulus_mpa": p.target_modulus_mpa, "target_depth_mm": p.target_depth_mm,
            "target_diameter_mm": p.target_diameter_mm, "status": plan.status, "extrapolating": plan.extrapolating,
            "entry_mm": aimed.entry_mm if aimed is not None else np.nan,
            "entry_shift_mm": plan.entry_shift_mm, "depth_correction_mm": plan.depth_correction_mm,
            "predicted_residual_mm": plan.residual_miss_mm, "predicted_bound_mm": plan.residual_miss_hi_mm,
            "approximation_mm": plan.approximation_mm,
            "predicted_naive_mm": plan.naive_miss_mm, "fe_naive_miss_mm": naive, "fe_plan_miss_mm": planned,
            "fe_plan_lateral_mm": lateral, "fe_depth_error_mm": depth_error,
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
        "median_abs_lateral_mm": float(df["fe_plan_lateral_mm"].abs().median()),
        "max_abs_lateral_mm": float(df["fe_plan_lateral_mm"].abs().max()),
        "max_abs_depth_error_mm": float(df["fe_depth_error_mm"].abs().max()),
        "goals": {"median_lateral_mm": 0.05, "max_lateral_mm": 0.2, "depth_mm": 0.05, "bound_coverage": 0.9},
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
    print(df[["group", "offset_mm", "status", "entry_shift_mm", "depth_correction_mm", "fe_naive_miss_mm", "fe_plan_lateral_mm",
              "fe_depth_error_mm", "predicted_bound_mm"]]
          .to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
