"""The planner verified by full FE with the needle where the plan puts it, the friction and support drawn from
their priors (issues 6, 27 and 28).

    .venv/bin/python scripts/verify_plans.py [--model champion] [--n 24] [--seed 7] [--mode priors|known]
                                             [--indentation-mm 6] [--out runs/reports/plan_verification_priors]

Configurations with asymmetric target motion are drawn from the Table I space (maximin LHS, ``--seed``):
partial support centred and misaligned, the hemisphere centred and misaligned, and the fully supported
cube misaligned. ``--mode priors`` (the default): each configuration's true friction and freed support
fraction are drawn from the planner's default priors (``PhantomEstimate``), which the plan is also given;
``--mode known``: friction 0.1 and the support known exactly, as the plan assumes (the check before the
priors existed). For each, the champion plans (``Planner.plan``, tolerance lifted so that every plan
states an aim), and the FE model, with the phantom fixed and the indentor moved (``entry_mm``) at the
configuration's true friction and support, simulates:

- naive aiming: the needle enters straight above the target (``entry_mm = o``) and advances to the planned
  depth ``d``: miss = distance between the tip (o, d) and the displaced target (o + u, d + v);
- the plan: the needle enters at the plan's entry ``e`` and advances to its insertion depth ``d + c``:
  miss = distance between (e, d + c) and (o + u, d + v); the target's final depth error is ``v - c``;
- with ``--mode priors``, a test push at the naive entry (``PUSH_DEPTHS``: force with ``FORCE_NOISE_N`` and the
  tracked target with ``TRACK_NOISE_MM`` of Gaussian noise, seeded), then the plan remade with it
  (``--measurements``) and checked the same way.

The runs are resumable campaigns (``runs/campaigns/plan_verification_<mode>``, and ``..._pushed`` for the
remade plans). Writes ``table.csv``,
``summary.json`` and ``misses.png``. Goals: the stated 90 % bound at least the FE miss in >= 90 % of the
configurations, before and after the push; after it, a median miss of at most 0.1 mm.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from fem.io import atomic_write_text
from fem.params import ModelConfig, PhantomParams
from planner.estimate import PhantomEstimate
from planner.narrowing import TestPush
from planner.planning import Planner
from sampling.campaign import run_points
from sampling.designs import lhs_design
from sampling.executors import make_executor
from sampling.space import table_i
from sampling.store import ResultStore, run_key

# (label, geometry, support, offset range or None for centred, share of the configurations)
GROUPS = (
    ("partial, centred", "cube", "partial", None, 5),
    ("partial, misaligned", "cube", "partial", (1.0, 4.0), 5),
    ("hemisphere, centred", "hemisphere", "full", None, 4),
    ("hemisphere, misaligned", "hemisphere", "full", (1.0, 4.0), 4),
    ("cube, misaligned", "cube", "full", (1.0, 4.0), 6),
)
PUSH_DEPTHS = (0.5, 1.0, 1.5, 2.0)
"""The test push: four steps to 2 mm at the naive entry."""
FORCE_NOISE_N, TRACK_NOISE_MM = 0.005, 0.01


def configurations(n: int, seed: int) -> list[tuple[str, PhantomParams]]:
    total = sum(g[-1] for g in GROUPS)
    out = []
    for k, (label, geometry, support, offsets, share) in enumerate(GROUPS):
        m = max(1, round(n * share / total))
        space = table_i(geometry, support)
        design = lhs_design(space, m, seed=seed + k)
        for (p, _), u in zip(design.points(), design.unit):
            o = 0.0 if offsets is None else offsets[0] + (offsets[1] - offsets[0]) * float(u[space.names.index("offset_mm")])
            out.append((label, p.replaced(offset_mm=round(o, 6), support_removed_fraction=0.5)))
    return out


def estimate_for(p: PhantomParams, mode: str) -> PhantomEstimate:
    """What the plan is told: the phantom exactly, and the priors (``priors``) or friction 0.1 and the support known."""
    return PhantomEstimate.from_params(p) if mode == "priors" else PhantomEstimate.from_params(p, friction=0.1, friction_sd=0.0,
                                                                                               support_edge_sd_mm=0.0)


def draw_truth(p: PhantomParams, mode: str, rng: np.random.Generator) -> tuple[PhantomParams, float]:
    """The configuration's true support fraction and friction: drawn from the plan's priors, or its assumptions."""
    est = estimate_for(p, mode)
    truth_cols = {prior.column: float(prior.column_of(prior.draw(rng, 1))[0]) for prior in est.priors()}
    fraction = round(truth_cols.get("support_removed_fraction", p.support_removed_fraction), 6)
    return p.replaced(support_removed_fraction=fraction), round(truth_cols.get("friction", est.friction), 6)


def fe_config(friction: float, indentation_mm: float, steps: int = 20) -> ModelConfig:
    return ModelConfig(indentation_mm=indentation_mm, friction=friction, load_steps=steps)


def push_from_table(table: pd.DataFrame, p: PhantomParams, config: ModelConfig, rng: np.random.Generator,
                    quantities: tuple[str, ...] = ("force_n", "target_u_mm", "target_v_mm"),
                    force_noise: float = FORCE_NOISE_N, track_noise: float = TRACK_NOISE_MM) -> TestPush:
    """A measured test push from an FE run: its load steps, with Gaussian noise on each reading."""
    g = table[(table["key"] == run_key(p, config)) & (table["status"] == "ok")].sort_values("indentation_mm")
    if g.empty:
        raise RuntimeError(f"the FE test push for {p} did not run")
    depth = g["indentation_mm"].to_numpy(float)
    values, sigma = {}, {}
    for q in quantities:
        s = force_noise if q == "force_n" else track_noise
        values[q] = g[q].to_numpy(float) + rng.normal(0.0, s, depth.size)
        sigma[q] = np.full(depth.size, s)
    return TestPush(depth, np.full(depth.size, p.entry_mm), values, sigma, "FE test push")


def at_depth(table: pd.DataFrame, p: PhantomParams | None, config: ModelConfig, depth: float) -> tuple[float, float]:
    """The FE target displacement (lateral, axial) at ``depth`` of the run of ``p`` under ``config``."""
    g = table[(table["key"] == run_key(p, config)) & (table["status"] == "ok")].sort_values("indentation_mm") if p is not None else table.iloc[:0]
    if g.empty:
        return float("nan"), float("nan")
    return (float(np.interp(depth, g["indentation_mm"], g["target_u_mm"])), float(np.interp(depth, g["indentation_mm"], g["target_v_mm"])))


def aimed(p: PhantomParams, plan) -> PhantomParams | None:  # noqa: ANN001 - a Plan
    return None if plan.entry_shift_mm is None else p.replaced(entry_mm=round(p.offset_mm + plan.entry_shift_mm, 9))


def fe_miss(table: pd.DataFrame, truth: PhantomParams, plan, config: ModelConfig, depth: float) -> dict[str, float]:  # noqa: ANN001
    """Lateral, depth and total FE miss of a plan's aim on the true phantom."""
    at = aimed(truth, plan)
    ua, va = at_depth(table, at, config, depth)
    lateral = truth.offset_mm + ua - (at.entry_mm if at is not None else np.nan)
    depth_error = va - (plan.depth_correction_mm if plan.depth_correction_mm is not None else np.nan)
    return {"lateral": lateral, "depth": depth_error, "miss": float(np.hypot(lateral, depth_error))}


def run(name: str, points: list, manifest: dict, workers: int) -> pd.DataFrame:
    """Run ``points`` as the resumable campaign ``runs/campaigns/NAME`` (one per phase: a campaign's points are
    fixed) and return its table."""
    store = ResultStore(Path("runs") / "campaigns" / name)
    executor = make_executor("process", workers)
    try:
        run_points(store, points, manifest, executor, progress=True)
    finally:
        executor.close()
    return store.table()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="champion", help="'champion' (shipped) or a model directory")
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--mode", choices=("priors", "known"), default="priors")
    ap.add_argument("--indentation-mm", type=float, default=6.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="default runs/reports/plan_verification_<mode>")
    ap.add_argument("--redraw", action="store_true", help="only redraw misses.png from the table.csv in --out (no FE)")
    args = ap.parse_args()
    out_dir = Path(args.out or Path("runs") / "reports" / f"plan_verification_{args.mode}")
    if args.redraw:
        return redraw(out_dir)
    planner = Planner.load(args.model)
    rng = np.random.default_rng(args.seed)
    d = args.indentation_mm
    rows, points = [], []
    for label, p in configurations(args.n, args.seed):
        truth, friction = draw_truth(p, args.mode, rng)
        config = fe_config(friction, d)
        plan = planner.plan(estimate_for(p, args.mode), d, tolerance_mm=100.0)  # verify the aim itself; status reported
        naive = truth.replaced(entry_mm=p.offset_mm)
        push_config = fe_config(friction, PUSH_DEPTHS[-1], len(PUSH_DEPTHS))
        rows.append({"group": label, "params": p, "truth": truth, "friction": friction, "config": config, "plan": plan,
                     "naive": naive, "push_config": push_config})
        points += [(naive, config)] + ([] if aimed(truth, plan) is None else [(aimed(truth, plan), config)])
        if args.mode == "priors":
            points.append((naive, push_config))
    name = f"plan_verification_{args.mode}"
    manifest = {"design": "plan_verification", "seed": args.seed, "space": None, "mode": args.mode, "model": args.model}
    table = run(name, points, manifest, args.workers)
    if args.mode == "priors":  # the plans remade with each configuration's test push, and their FE checks
        noise = np.random.default_rng(args.seed + 1000)
        for r in rows:
            push = push_from_table(table, r["naive"], r["push_config"], noise)
            r["push"] = push
            r["plan_pushed"] = planner.plan(estimate_for(r["params"], args.mode), d, tolerance_mm=100.0, measurements=push)
        table = pd.concat([table, run(f"{name}_pushed", [(aimed(r["truth"], r["plan_pushed"]), r["config"]) for r in rows
                                                          if aimed(r["truth"], r["plan_pushed"]) is not None],
                                      manifest, args.workers)], ignore_index=True)

    out = []
    for r in rows:
        p, truth, plan, config = r["params"], r["truth"], r["plan"], r["config"]
        un, vn = at_depth(table, r["naive"], config, d)
        naive = float(np.hypot(un, vn))
        m = fe_miss(table, truth, plan, config, d)
        row = {
            "group": r["group"], "geometry": p.geometry, "support": p.support, "offset_mm": p.offset_mm,
            "skin_modulus_mpa": p.skin_modulus_mpa, "skin_thickness_mm": p.skin_thickness_mm,
            "target_modulus_mpa": p.target_modulus_mpa, "target_depth_mm": p.target_depth_mm,
            "target_diameter_mm": p.target_diameter_mm, "true_friction": r["friction"],
            "true_support_removed_fraction": truth.support_removed_fraction if p.support == "partial" else np.nan,
            "status": plan.status, "extrapolating": plan.extrapolating, "entry_shift_mm": plan.entry_shift_mm,
            "depth_correction_mm": plan.depth_correction_mm, "predicted_residual_mm": plan.residual_miss_mm,
            "predicted_bound_mm": plan.residual_miss_hi_mm, "predicted_naive_mm": plan.naive_miss_mm,
            "fe_naive_miss_mm": naive, "fe_plan_miss_mm": m["miss"], "fe_plan_lateral_mm": m["lateral"],
            "fe_depth_error_mm": m["depth"],
        }
        if "plan_pushed" in r:
            q, mp = r["plan_pushed"], fe_miss(table, truth, r["plan_pushed"], config, d)
            post = {i["name"]: i for i in (q.narrowing or {}).get("inputs", [])}
            row.update({
                "pushed_status": q.status, "pushed_entry_shift_mm": q.entry_shift_mm, "pushed_bound_mm": q.residual_miss_hi_mm,
                "pushed_fe_miss_mm": mp["miss"], "pushed_fe_lateral_mm": mp["lateral"], "pushed_fe_depth_error_mm": mp["depth"],
                "pushed_friction_mean": post.get("friction", {}).get("mean", np.nan),
                "pushed_friction_sd": post.get("friction", {}).get("sd", np.nan),
                "pushed_effective_draws": (q.narrowing or {}).get("effective_draws", np.nan),
                "pushed_chi2": (q.narrowing or {}).get("best_chi2", np.nan),
            })
        out.append(row)
    df = pd.DataFrame(out)
    atomic_write_text(out_dir / "table.csv", df.to_csv(index=False))
    summary = {
        "configurations": int(len(df)), "mode": args.mode, "model": args.model, "indentation_mm": d,
        "fe_failures": int(df["fe_plan_miss_mm"].isna().sum() + df["fe_naive_miss_mm"].isna().sum()),
        "median_naive_miss_mm": float(df["fe_naive_miss_mm"].median()), "median_plan_miss_mm": float(df["fe_plan_miss_mm"].median()),
        "max_abs_lateral_mm": float(df["fe_plan_lateral_mm"].abs().max()),
        "median_abs_lateral_mm": float(df["fe_plan_lateral_mm"].abs().median()),
        "max_abs_depth_error_mm": float(df["fe_depth_error_mm"].abs().max()),
        "plan_miss_within_bound": float((df["fe_plan_miss_mm"] <= df["predicted_bound_mm"]).mean()),
        "refused_at_1mm": int((df["predicted_bound_mm"] > 1.0).sum()),
        "per_group": {g: {"n": int(len(s)), "median_naive_mm": float(s["fe_naive_miss_mm"].median()),
                          "median_plan_mm": float(s["fe_plan_miss_mm"].median()),
                          "median_bound_mm": float(s["predicted_bound_mm"].median())} for g, s in df.groupby("group")},
    }
    if "pushed_fe_miss_mm" in df:
        summary.update({
            "pushed_median_miss_mm": float(df["pushed_fe_miss_mm"].median()),
            "pushed_max_miss_mm": float(df["pushed_fe_miss_mm"].max()),
            "pushed_miss_within_bound": float((df["pushed_fe_miss_mm"] <= df["pushed_bound_mm"]).mean()),
            "pushed_refused_at_1mm": int((df["pushed_bound_mm"] > 1.0).sum()),
        })
        for g, s in df.groupby("group"):
            summary["per_group"][g].update({"pushed_median_mm": float(s["pushed_fe_miss_mm"].median()),
                                            "pushed_median_bound_mm": float(s["pushed_bound_mm"].median())})
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1))
    figure(df, out_dir / "misses.png")
    cols = ["group", "offset_mm", "true_friction", "fe_naive_miss_mm", "fe_plan_miss_mm", "predicted_bound_mm"]
    cols += [c for c in ("pushed_fe_miss_mm", "pushed_bound_mm", "pushed_friction_mean") if c in df]
    print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(json.dumps(summary, indent=1))
    return 0


def figure(df: pd.DataFrame, path: Path) -> None:
    """Per configuration, on one log axis: the FE miss of naive aiming, of the plan, and the plan's stated bound
    (and the same after the test push); configurations grouped and labelled by group, largest naive miss first."""

    pushed = "pushed_fe_miss_mm" in df
    panels = [("fe_plan_miss_mm", "predicted_bound_mm", "plan" + (" with the priors" if "true_friction" in df else ""))]
    if pushed:
        panels.append(("pushed_fe_miss_mm", "pushed_bound_mm", "remade with a test push"))
    df = df.sort_values(["group", "fe_naive_miss_mm"], ascending=[True, False]).reset_index(drop=True)
    gap = 0.8  # between groups
    y, ticks, labels, at = [], [], [], 0.0
    for g, s in df.groupby("group", sort=False):
        ys = at + np.arange(len(s))
        y.extend(ys)
        ticks.append(ys.mean())
        labels.append(f"{g} ({len(s)})")
        at = ys[-1] + 1 + gap
    y = np.array(y)
    fig = Figure(figsize=(5.2 * len(panels) + 1.6, 0.2 * len(df) + 1.8), constrained_layout=True)
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    values = df[["fe_naive_miss_mm", *[c for p in panels for c in p[:2]]]].to_numpy()
    lo, hi = 0.5 * float(np.nanmin(values[values > 0])), 2.0 * float(np.nanmax(values))
    for ax, (miss, bound, title) in zip(axes, panels):
        ax.hlines(y, df[miss], df["fe_naive_miss_mm"], color="0.85", lw=1, zorder=1)
        ax.scatter(df["fe_naive_miss_mm"], y, s=22, color="#c2410c", label="naive aim (FE)", zorder=3)
        ax.scatter(df[miss], y, s=22, color="#1f5fbf", label="planned aim (FE)", zorder=3)
        ax.scatter(df[bound], y, marker="|", s=90, color="#1f5fbf", label="stated 90 % bound", zorder=2)
        covered = (df[miss] <= df[bound]).mean()
        ax.set_title(f"{title}: median miss {df['fe_naive_miss_mm'].median():.2f} -> {df[miss].median():.3f} mm; "
                     f"bound covers {100 * covered:.0f} %", fontsize=9)
        ax.set_xscale("log")
        ax.set_xlim(lo, hi)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.set_xlabel("miss distance in FE (mm, log scale)")
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].set_yticks(ticks, labels)
    axes[0].invert_yaxis()
    axes[0].legend(fontsize="x-small", loc="lower left", frameon=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def redraw(out_dir: Path) -> int:
    """The figure again from a committed ``table.csv`` (no FE run)."""
    figure(pd.read_csv(out_dir / "table.csv"), out_dir / "misses.png")
    print(f"redrew {out_dir / 'misses.png'} from {out_dir / 'table.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
