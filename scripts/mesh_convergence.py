"""Mesh-convergence study of one of the paper's cases (default: the baseline cube, case 1): target motion
and force against DOFs.

    .venv/bin/python scripts/mesh_convergence.py [--case cube_full|cube_partial|hemisphere] [--out runs/convergence]
                                                 [--refinements 0.7071 1 1.4142 2 2.8284] [--orders 1 2]

Writes ``mesh_convergence.csv`` (one row per mesh), ``mesh_convergence.json`` (the rows, the Richardson
estimates and the production mesh's error against them) and ``mesh_convergence.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import logging
import sys
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from fem.convergence import convergence_study, extrapolate
from fem.io import atomic_write_bytes, atomic_write_text
from fem.params import ModelConfig, PhantomParams

PRODUCTION = 1.0


def main(refinements=(0.7071, 1.0, 1.4142, 2.0, 2.8284), orders=(1, 2), out: Path = Path("runs/convergence"),
         case: str = "cube_full") -> dict:
    from fem.cases import paper_cases

    params = paper_cases()[case]
    rows = convergence_study(params, refinements, orders, ModelConfig())
    table = pd.DataFrame([dataclasses.asdict(r) for r in rows])
    summary: dict = {"params": params.to_dict(), "config": ModelConfig().to_dict(), "rows": table.to_dict("records")}
    for order in orders:
        for quantity in ("target_motion_mm", "force_n"):
            key = f"P{order}_{quantity}"
            try:
                est = extrapolate(rows, order, quantity)
            except ValueError as exc:
                summary[key] = {"error": str(exc)}
                continue
            prod = table[(table.order == order) & (table.refinement == PRODUCTION)][quantity]
            entry = {
                "extrapolated": est.value,
                "observed_order": None if est.order != est.order else est.order,
                "uncertainty": est.uncertainty,
                "method": est.method,
            }
            if len(prod):
                entry["production"] = float(prod.iloc[0])
                entry["production_rel_error"] = float(prod.iloc[0] / est.value - 1.0)
            summary[key] = entry
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "mesh_convergence.csv", table.to_csv(index=False))
    atomic_write_text(out / "mesh_convergence.json", json.dumps(summary, indent=2))
    _figure(table, summary, out / "mesh_convergence.png", case)
    return summary


def _figure(table: pd.DataFrame, summary: dict, path: Path, case: str = "cube_full") -> None:
    fig = Figure(figsize=(9.0, 3.6))
    for k, (quantity, label) in enumerate((("target_motion_mm", "target motion (mm)"), ("force_n", "indentor force (N)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        for order, marker in ((1, "s"), (2, "o")):
            sub = table[table.order == order].sort_values("dofs")
            if sub.empty:
                continue
            line = ax.semilogx(sub.dofs, sub[quantity], marker=marker, label=f"P{order}")[0]
            est = summary.get(f"P{order}_{quantity}", {})
            if "extrapolated" in est:
                ax.axhline(est["extrapolated"], color=line.get_color(), ls=":", lw=1, label=f"P{order} Richardson")
        prod = table[(table.order == 2) & (table.refinement == PRODUCTION)]
        if len(prod):
            ax.plot(prod.dofs, prod[quantity], "k*", ms=10, label="production (P2)")
        ax.set_xlabel("DOFs")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", frameon=False)
    from fem.cases import CASE_LABELS

    fig.suptitle(f"Mesh convergence, {CASE_LABELS[case]}, 6 mm indentation", fontsize="medium")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/convergence"))
    ap.add_argument("--refinements", type=float, nargs="+", default=[0.7071, 1.0, 1.4142, 2.0, 2.8284])
    ap.add_argument("--orders", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--case", choices=("cube_full", "cube_partial", "hemisphere"), default="cube_full")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
    s = main(tuple(a.refinements), tuple(a.orders), a.out, a.case)
    print(json.dumps({k: v for k, v in s.items() if k.startswith("P")}, indent=2))
