"""The sensitivity report: one HTML page with the Sobol indices, the one-at-a-time curves and a summary.

Inputs are what campaigns stored: the FE Sobol table written by ``targetmotion sobol`` and the one-at-a-time
campaign (design ``oat``). Every number on the page is read from those files.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fem.pages import figure_uri, write_page
from sampling.designs import Design
from sampling.store import ResultStore, run_key

logger = logging.getLogger(__name__)

PAPER_OAT_PCT = {
    # parameter: (from, to, the paper's change in percent at 6 mm)
    "skin_modulus_mpa": (0.5, 5.0, 239.0),
    "skin_thickness_mm": (1.0, 2.0, 54.0),
    "target_depth_mm": (25.0, 15.0, 131.0),
}
LABELS = {
    "skin_thickness_mm": "skin thickness (mm)",
    "skin_modulus_mpa": "skin modulus (MPa)",
    "target_modulus_mpa": "target modulus (MPa)",
    "target_diameter_mm": "target diameter (mm)",
    "target_depth_mm": "target depth (mm)",
    "offset_mm": "indentor/target offset (mm)",
}


def oat_curves(design: Design, store: ResultStore, depth_mm: float = 6.0) -> pd.DataFrame:
    """Target motion along each one-at-a-time sweep: columns parameter, value, motion_mm."""
    table = store.table()
    ok = table[(table["status"] == "ok")]
    final = {}
    for k, g in ok.groupby("key"):
        g = g.sort_values("step")
        final[k] = float(np.interp(depth_mm, g["indentation_mm"], g["target_motion_mm"]))
    varies = design.options["varies"]
    rows = []
    points = design.points()
    base_motion = final.get(run_key(*points[0]))
    for name in design.space.names:
        rows.append({"parameter": name, "value": design.space.base_value(name), "motion_mm": base_motion})
        for i, v in enumerate(varies):
            if v == name:
                rows.append({"parameter": name, "value": float(design.values[i, design.space.names.index(name)]),
                             "motion_mm": final.get(run_key(*points[i]), np.nan)})
    return pd.DataFrame(rows).sort_values(["parameter", "value"]).reset_index(drop=True)


def _baseline_motion(curves: pd.DataFrame) -> float:
    """The baseline's motion: the value every sweep shares (the base row is listed once per parameter)."""
    counts = curves["motion_mm"].round(12).value_counts()
    return float(counts.index[0])


def oat_changes(curves: pd.DataFrame, motion_at) -> pd.DataFrame:  # noqa: ANN001 - a callable(parameter, value)
    rows = []
    for name, (lo, hi, paper) in PAPER_OAT_PCT.items():
        a, b = motion_at(name, lo), motion_at(name, hi)
        rows.append({"parameter": name, "from_value": lo, "to_value": hi, "ours_pct": 100 * (b / a - 1), "paper_pct": paper,
                     "same_sign": bool(np.sign(b - a) == np.sign(paper))})
    return pd.DataFrame(rows)


def surrogate_comparison(fe: pd.DataFrame, sur: pd.DataFrame, depth: float) -> pd.DataFrame:
    """FE indices (its largest N) beside the surrogate's (its largest N) at ``depth``, per parameter."""
    a = fe[(fe["N"] == fe["N"].max()) & (fe["depth_mm"] == depth)].set_index("parameter")
    b = sur[(sur["N"] == sur["N"].max()) & (sur["depth_mm"] == depth)].set_index("parameter")
    if b.empty:
        raise ValueError(f"surrogate Sobol table: no indices at {depth:g} mm (depths there: "
                         f"{sorted(sur['depth_mm'].unique())}); run `targetmotion sobol --model surrogate --depths {depth:g}`")
    rows = []
    for name in a.index:
        r = {"parameter": name, "N_fe": int(fe["N"].max()), "N_surrogate": int(sur["N"].max())}
        for k in ("S1", "ST"):
            r[f"{k}_fe"], r[f"{k}_fe_conf"] = a.at[name, k], a.at[name, f"{k}_conf"]
            r[f"{k}_surrogate"], r[f"{k}_surrogate_conf"] = b.at[name, k], b.at[name, f"{k}_conf"]
            gap = abs(r[f"{k}_fe"] - r[f"{k}_surrogate"])
            r[f"{k}_agree"] = bool(gap <= r[f"{k}_fe_conf"] + r[f"{k}_surrogate_conf"])
        rows.append(r)
    return pd.DataFrame(rows)


def _comparison(cmp: pd.DataFrame, depth: float) -> dict:
    """The page's FE-against-surrogate section: its figure and rows."""
    fig = Figure(figsize=(7.5, 3.2))
    ax = fig.add_subplot()
    x = np.arange(len(cmp))
    ax.bar(x - 0.2, cmp["ST_fe"], 0.4, yerr=cmp["ST_fe_conf"], capsize=3, label=f"FE, N={cmp['N_fe'].iloc[0]}")
    ax.bar(x + 0.2, cmp["ST_surrogate"], 0.4, yerr=cmp["ST_surrogate_conf"], capsize=3,
           label=f"surrogate, N={cmp['N_surrogate'].iloc[0]}")
    ax.set_xticks(x, [LABELS.get(n, n) for n in cmp["parameter"]], rotation=25, ha="right", fontsize="small")
    ax.set_ylabel(f"total index ST at {depth:g} mm")
    ax.legend(frameon=False)
    rows = [dict(r._asdict(), parameter=LABELS.get(r.parameter, r.parameter)) for r in cmp.itertuples(index=False)]
    return {"figure": figure_uri(fig), "rows": rows, "n_fe": int(cmp["N_fe"].iloc[0]),
            "n_surrogate": int(cmp["N_surrogate"].iloc[0]), "agree": int((cmp["S1_agree"] & cmp["ST_agree"]).sum())}


def write_report(sobol: pd.DataFrame, curves: pd.DataFrame, changes: pd.DataFrame, out: Path, title: str,
                 surrogate_sobol: pd.DataFrame | None = None) -> Path:
    """Write ``out/index.html`` with the figures embedded; return its path. With ``surrogate_sobol`` (the table
    of ``targetmotion sobol --model surrogate``) the page compares the FE indices with the surrogate's."""
    final = sobol[sobol["N"] == sobol["N"].max()]
    depth = final["depth_mm"].max()
    at = final[final["depth_mm"] == depth].set_index("parameter")
    fig = Figure(figsize=(7.5, 3.2))
    ax = fig.add_subplot()
    x = np.arange(len(at))
    ax.bar(x - 0.2, at["S1"], 0.4, yerr=at["S1_conf"], capsize=3, label="first order S1")
    ax.bar(x + 0.2, at["ST"], 0.4, yerr=at["ST_conf"], capsize=3, label="total ST")
    ax.set_xticks(x, [LABELS.get(n, n) for n in at.index], rotation=25, ha="right", fontsize="small")
    ax.set_ylabel(f"Sobol index, motion at {depth:g} mm")
    ax.legend(frameon=False)
    bars = figure_uri(fig)

    fig = Figure(figsize=(10, 5.5))
    names = list(dict.fromkeys(curves["parameter"]))
    change = 100.0 * (curves["motion_mm"] / _baseline_motion(curves) - 1.0)
    lim = max(5.0, float(np.nanmax(np.abs(change)))) * 1.1
    for k, name in enumerate(names):
        ax = fig.add_subplot(2, 3, k + 1)
        sel = curves["parameter"] == name
        ax.plot(curves.loc[sel, "value"], change[sel], "o-")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylim(-lim, lim)  # one range for every panel: small effects look small
        ax.set_xlabel(LABELS.get(name, name), fontsize="small")
        ax.set_ylabel("change of target motion (%)", fontsize="small")
        if name.endswith("modulus_mpa"):
            ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    oat_png = figure_uri(fig)

    conv = sobol[sobol["depth_mm"] == depth]
    fig = Figure(figsize=(7.5, 3.2))
    ax = fig.add_subplot()
    for name, g in conv.groupby("parameter"):
        ax.errorbar(g["N"], g["ST"], yerr=g["ST_conf"], marker="o", capsize=2, label=LABELS.get(name, name))
    ax.set_xscale("log", base=2)
    ax.set_xlabel("Saltelli base sample N")
    ax.set_ylabel("total index ST")
    ax.legend(fontsize="x-small", frameon=False, ncol=2)
    conv_png = figure_uri(fig)

    ranked = at.sort_values("ST", ascending=False)
    important = [LABELS.get(n, n) for n, r in ranked.iterrows() if r["ST"] - r["ST_conf"] > 0.05]
    minor = [LABELS.get(n, n) for n, r in ranked.iterrows() if r["ST"] + r["ST_conf"] < 0.05]
    summary = (
        f"At {depth:g} mm indentation, {', '.join(important) or 'no parameter'} "
        f"{'dominate' if len(important) > 1 else 'dominates'} the variance of target motion over the Table I ranges; "
        f"{', '.join(minor) or 'none'} matter little (total index below 0.05 with its interval). For pre-operative "
        "planning, the first group must be measured (elastography, imaging) before the prediction can be trusted."
    )
    table = at[["S1", "S1_conf", "ST", "ST_conf"]].rename(index=LABELS).to_html(float_format=lambda v: f"{v:.3f}")
    changes = [dict(r._asdict(), parameter=LABELS.get(r.parameter, r.parameter)) for r in changes.itertuples(index=False)]
    comparison = None if surrogate_sobol is None else _comparison(surrogate_comparison(sobol, surrogate_sobol, depth), depth)
    path = write_page(Path(out) / "index.html", "sensitivity.html", title=title, summary=summary, bars=bars, table=table,
                      convergence=conv_png, oat=oat_png, changes=changes, comparison=comparison, width="60em")
    return path
