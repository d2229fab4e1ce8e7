"""How good is "shift the target instead of the needle"? The FE model with the indentor moved on the skin
against the FE model with the target moved the other way (issue 28).

    .venv/bin/python scripts/entry_approximation.py [--indentation-mm 6] [--workers 2]
                                                    [--out runs/reports/entry_approximation]

For each case (cube with full and with partial support, hemisphere), target offset ``o`` and entry ``e``
(the needle's lateral position on the skin; the planner's own proposal among them), two production-mesh
FE runs with the same needle/target misalignment ``o - e``:

- target moved: the indentor on the reference line, the target at ``o - e`` (what the surrogate was
  trained on, and what the planner assumed);
- needle moved: the indentor at ``e``, the target where it is, at ``o``.

A plan that puts the target on the needle path under the first model misses, under the second, by the
difference of the lateral motions ``du`` laterally and ends the target ``dv`` deeper or shallower than
planned. Also "together" rows: indentor and target both moved by ``e`` (the boundary effect alone).
Both runs of every row are in one resumable store (``runs/campaigns/entry_approximation``). Writes
``table.csv``, ``table.md``, ``summary.json`` and ``approximation.png``, and the planner's error model
``planner/entry_error.json`` (per case, the largest ``|du| / |e|`` and ``|dv| / |e|`` over the rows): until
the surrogate learns the entry position, the planner adds that error to its bound.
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
from sampling.executors import make_executor
from sampling.store import ResultStore, run_key

ROOT = Path(__file__).resolve().parents[1]
CASES = (("cube", "full"), ("cube", "partial"), ("hemisphere", "full"))
OFFSETS = (0.0, 2.5)
ENTRIES = (-2.0, 1.0, 2.0, 4.0)
GOALS = {"lateral_mm": 0.02, "depth_mm": 0.05}
"""Issue 28: above these differences the surrogate must learn the entry position as an input."""


def planned_entry(p: PhantomParams, indentation_mm: float) -> float | None:
    """The shipped champion's proposed entry position (phantom frame), if it plans."""
    from planner.planning import Planner

    plan = Planner.load("champion").plan(p, indentation_mm, tolerance_mm=100.0)
    return None if plan.entry_shift_mm is None else round(p.offset_mm + plan.entry_shift_mm, 6)


def rows_to_run(indentation_mm: float) -> list[dict]:
    rows = []
    for geometry, support in CASES:
        for o in OFFSETS:
            base = PhantomParams(geometry=geometry, support=support, offset_mm=o)
            entries = list(ENTRIES)
            e_plan = planned_entry(base, indentation_mm)
            if e_plan is not None and all(abs(e_plan - e) > 1e-6 for e in entries):
                entries.append(e_plan)
            for e in entries:
                kind = "planned" if e_plan is not None and abs(e - e_plan) < 1e-6 else "grid"
                rows.append({"case": f"{geometry}_{support}", "offset_mm": o, "entry_mm": e, "row": kind,
                             "moved_target": base.replaced(offset_mm=round(o - e, 9)), "moved_needle": base.replaced(entry_mm=e)})
        together = PhantomParams(geometry=geometry, support=support)
        rows.append({"case": f"{geometry}_{support}", "offset_mm": 3.0, "entry_mm": 3.0, "row": "together",
                     "moved_target": together, "moved_needle": together.replaced(offset_mm=3.0, entry_mm=3.0)})
    return rows


def main(indentation_mm: float = 6.0, workers: int = 2, out: Path = ROOT / "runs" / "reports" / "entry_approximation") -> dict:
    config = ModelConfig(indentation_mm=indentation_mm)
    rows = rows_to_run(indentation_mm)
    store = ResultStore(ROOT / "runs" / "campaigns" / "entry_approximation")
    points = list({run_key(p, config): (p, config) for r in rows for p in (r["moved_target"], r["moved_needle"])}.values())
    executor = make_executor("process" if workers > 1 else "inprocess", workers, None)
    try:
        run_points(store, points, None, executor, progress=True)
    finally:
        executor.close()
    table = store.table()
    final = table[table["status"] == "ok"].sort_values("step").groupby("key").tail(1).set_index("key")

    def motion(p: PhantomParams) -> tuple[float, float, float]:
        r = final.loc[run_key(p, config)]
        return float(r["target_u_mm"]), float(r["target_v_mm"]), float(r["force_n"])

    records = []
    for r in rows:
        ua, va, fa = motion(r["moved_target"])
        ub, vb, fb = motion(r["moved_needle"])
        mis = r["offset_mm"] - r["entry_mm"]
        records.append({"case": r["case"], "row": r["row"], "offset_mm": r["offset_mm"], "entry_mm": r["entry_mm"],
                        "misalignment_mm": mis, "u_target_moved_mm": ua, "u_needle_moved_mm": ub,
                        "v_target_moved_mm": va, "v_needle_moved_mm": vb, "du_mm": ub - ua, "dv_mm": vb - va,
                        "dforce_rel": fb / fa - 1.0,
                        "lateral_miss_target_moved_mm": mis + ua, "lateral_miss_needle_moved_mm": mis + ub})
    df = pd.DataFrame(records)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "table.csv", df.to_csv(index=False))
    shown = df.drop(columns=["lateral_miss_target_moved_mm", "lateral_miss_needle_moved_mm"])
    atomic_write_text(out / "table.md", shown.to_markdown(index=False, floatfmt=".4f") + "\n")
    shifted = df[df["row"] != "together"]
    summary = {
        "indentation_mm": indentation_mm,
        "largest_du_mm": float(shifted["du_mm"].abs().max()),
        "largest_dv_mm": float(shifted["dv_mm"].abs().max()),
        "largest_du_by_case_mm": shifted.groupby("case")["du_mm"].apply(lambda s: float(s.abs().max())).to_dict(),
        "largest_dv_by_case_mm": shifted.groupby("case")["dv_mm"].apply(lambda s: float(s.abs().max())).to_dict(),
        "planned_rows": df[df["row"] == "planned"][["case", "offset_mm", "entry_mm", "du_mm", "dv_mm"]].to_dict("records"),
        "together_rows": df[df["row"] == "together"][["case", "du_mm", "dv_mm", "dforce_rel"]].to_dict("records"),
        "goals_mm": GOALS,
    }
    summary["surrogate_needs_entry"] = bool(summary["largest_du_mm"] > GOALS["lateral_mm"] or summary["largest_dv_mm"] > GOALS["depth_mm"])
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    slopes = shifted[shifted["entry_mm"].abs() >= 0.5].assign(
        ku=lambda d: d["du_mm"].abs() / d["entry_mm"].abs(), kv=lambda d: d["dv_mm"].abs() / d["entry_mm"].abs())
    model = {"source": "scripts/entry_approximation.py (production mesh, FE with the needle moved against the target moved)",
             "indentation_mm": indentation_mm,
             "per_case": {c: {"lateral_per_mm": float(g["ku"].max()), "depth_per_mm": float(g["kv"].max())}
                          for c, g in slopes.groupby("case")}}
    atomic_write_text(ROOT / "planner" / "entry_error.json", json.dumps(model, indent=1) + "\n")
    _figure(shifted, out / "approximation.png")
    print(shown.to_markdown(index=False, floatfmt=".4f"))
    print(json.dumps(summary, indent=1))
    return summary


def _figure(df: pd.DataFrame, path: Path) -> None:
    fig = Figure(figsize=(9, 3.6))
    titles = {"du_mm": "lateral: needle moved - target moved (mm)", "dv_mm": "depth: needle moved - target moved (mm)"}
    markers = {"cube_full": "o", "cube_partial": "s", "hemisphere_full": "^"}
    for k, (col, title) in enumerate(titles.items()):
        ax = fig.add_subplot(1, 2, k + 1)
        for case, g in df.groupby("case"):
            for o, h in g.groupby("offset_mm"):
                ax.plot(h["entry_mm"], h[col], markers[case], ls="", label=f"{case.replace('_', ', ')} support, target at {o:g} mm")
        goal = GOALS["lateral_mm" if col == "du_mm" else "depth_mm"]
        ax.axhspan(-goal, goal, color="0.9", zorder=0, label=f"within {goal:g} mm")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("needle entry on the skin (mm from the reference line)")
        ax.set_title(title, fontsize="medium")
    fig.axes[0].legend(fontsize="x-small", frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--indentation-mm", type=float, default=6.0, help="indentation of every run (default 6)")
    ap.add_argument("--workers", type=int, default=2, help="FE processes (default 2)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "reports" / "entry_approximation", help="report directory")
    a = ap.parse_args()
    main(a.indentation_mm, a.workers, a.out)
