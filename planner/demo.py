"""``targetmotion demo``: the main job of ``make demo``, offline, on the committed champion.

Loads the champion shipped with the package, plans for the paper's three experimental cases (case 1's
phantom is Table I's baseline) at the paper's 6 mm indentation, with the default friction and support priors, then
case 2 again with the example test push shipped with the package (``planner/examples/test_push.csv``),
prints the plans, and writes ``index.html`` (a table and a figure), ``plans.png`` and ``plans.json`` to ``--out``
(default ``demo/`` in the state home; ``make demo`` names ``runs/demo``).
"""

from __future__ import annotations

import argparse
import base64
import json
import logging
from pathlib import Path
from typing import Any

from fem.cases import CASE_LABELS, paper_cases
from fem.io import atomic_write_text
from fem.paths import home_path
from fem.params import PhantomParams

logger = logging.getLogger(__name__)


def demo_phantoms() -> dict[str, tuple[str, PhantomParams]]:
    """The paper's cases; case 1's phantom is Table I's baseline, so it is planned once."""
    labels = {**CASE_LABELS, "cube_full": f"{CASE_LABELS['cube_full']} (the Table I baseline)"}
    return {k: (labels[k], p) for k, p in paper_cases().items()}


SHORT = {"cube_full": "case 1: cube, full support", "cube_partial": "case 2: cube, partial support",
         "hemisphere": "case 3: hemisphere", "cube_partial_push": "case 2, narrowed by a test push"}
"""Figure labels (the table gives the full ones)."""


def _figure(plans: dict[str, Any]):  # noqa: ANN202 - a matplotlib Figure
    """Target motion per phantom, and the miss of naive aiming against the planned bound on a log axis (a planned
    miss of microns and a naive one of millimetres both readable)."""
    import numpy as np
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    names = list(plans)[::-1]  # top to bottom in the table's order
    y = np.arange(len(names))
    labels = [SHORT.get(n, n) for n in names]
    fig = Figure(figsize=(10.5, 0.55 * len(names) + 1.9), constrained_layout=True)
    ax, bx = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [1, 1.25]})
    motion = np.array([plans[n].motion_mm for n in names])
    err = np.array([[plans[n].motion_mm - plans[n].motion_lo_mm for n in names],
                    [plans[n].motion_hi_mm - plans[n].motion_mm for n in names]])
    ax.barh(y, motion, xerr=err, capsize=3, color="#7a1f4d", alpha=0.8)
    for yi, m, hi in zip(y, motion, err[1]):
        ax.annotate(f"{m:.2f}", (m + hi, yi), xytext=(6, -3), textcoords="offset points", fontsize="small")
    ax.set_yticks(y, labels)
    ax.set_xlabel("predicted target motion (mm), 90 % interval")
    ax.set_xlim(0, 1.3 * float((motion + err[1]).max()))
    naive = np.array([plans[n].naive_miss_mm for n in names])
    bound = np.array([plans[n].residual_miss_hi_mm for n in names])
    refused = [plans[n].status != "ok" for n in names]
    bx.barh(y + 0.2, naive, 0.38, color="#c2410c", label="naive aim: straight above the target")
    bars = bx.barh(y - 0.2, bound, 0.38, color="#1f5fbf", label="planned aim: 90 % bound on the miss")
    for bar, r in zip(bars, refused):
        if r:
            bar.set_hatch("//")
            bar.set_facecolor("#c9d6ea")
    for yi, a, b, r in zip(y, naive, bound, refused):
        bx.annotate(f"{a:.2f}", (a, yi + 0.2), xytext=(4, -3), textcoords="offset points", fontsize="x-small")
        bx.annotate(f"{b:.3f}" + (" refused" if r else ""), (b, yi - 0.2), xytext=(4, -3), textcoords="offset points",
                    fontsize="x-small")
    bx.set_xscale("log")
    bx.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bx.set_xlim(0.5 * float(min(naive.min(), bound.min())), 8 * float(max(naive.max(), bound.max())))
    bx.set_xlabel("miss distance (mm, log scale)")
    bx.legend(loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2, frameon=False, fontsize="small")
    return fig


def _signed(value: float | None) -> str:
    return "refused" if value is None else f"{value:+.3f}"


def write_html(plans: dict[str, Any], labels: dict[str, str], path: Path, version: str) -> Path:
    """The page (table and figure) at ``path``, and the figure beside it as ``plans.png``."""
    from fem.io import atomic_write_bytes
    from fem.pages import figure_uri, write_page

    fig = _figure(plans)
    uri = figure_uri(fig, dpi=110)
    atomic_write_bytes(path.with_name("plans.png"), base64.b64decode(uri.split(",", 1)[1]))
    rows = [{"label": labels[n], "status": p.status, "motion": p.motion_mm, "lo": p.motion_lo_mm, "hi": p.motion_hi_mm,
             "u": p.displacement_mm[0], "v": p.displacement_mm[1], "shift": _signed(p.entry_shift_mm),
             "depth": _signed(p.depth_correction_mm), "naive": p.naive_miss_mm, "miss": p.residual_miss_mm,
             "bound": p.residual_miss_hi_mm, "notes": "; ".join(p.reasons)} for n, p in plans.items()]
    return write_page(path, "demo.html", title="Needle insertion plans for the paper's phantoms", rows=rows,
                      indentation_mm=f"{next(iter(plans.values())).indentation_mm:g}", figure=uri,
                      version=f"model {version}")


def _demo(args: argparse.Namespace) -> int:
    from planner.planning import Planner

    planner = Planner.load(args.model)
    phantoms = demo_phantoms()
    plans = {name: planner.plan(p, args.indentation_mm) for name, (_, p) in phantoms.items()}
    from planner.narrowing import example_push

    push = example_push()
    plans["cube_partial_push"] = planner.plan(phantoms["cube_partial"][1], args.indentation_mm, measurements=push)
    out = Path(args.out) if args.out else home_path("demo")
    labels = {n: label for n, (label, _) in phantoms.items()}
    labels["cube_partial_push"] = "case 2, narrowed by a test push (planner/examples/test_push.csv)"
    atomic_write_text(out / "plans.json", json.dumps({n: p.to_dict() for n, p in plans.items()}, indent=1))
    page = write_html(plans, labels, out / "index.html", planner.version)
    if args.json:
        print(json.dumps({"plans": {n: p.to_dict() for n, p in plans.items()}, "html": str(page)}))
        return 0
    for name, p in plans.items():
        print(f"== {labels[name]}")
        print(p.summary())
        print()
    print(f"summary: {page}\nplans:   {out / 'plans.json'}")
    return 0


def register(subparsers: Any) -> None:
    d = subparsers.add_parser("demo", help="plans for the paper's phantoms with the shipped champion (make demo's job)")
    from surrogate.registry import MODEL_CHOICES

    d.add_argument("--model", default="champion", metavar="MODEL", help=f"{MODEL_CHOICES} (default champion)")
    d.add_argument("--indentation-mm", type=float, default=6.0, metavar="MM", help="skin indentation before puncture (default 6)")
    d.add_argument("--out", metavar="DIR", help="where the page and plans.json go (default: demo/ in the state home, "
                                                "$TARGETMOTION_HOME)")
    d.add_argument("--json", action="store_true", help="print the plans as one JSON object")
    d.set_defaults(func=_demo)
