"""The sensitivity report: one HTML page with the Sobol indices, the one-at-a-time curves and a summary.

Inputs are what campaigns stored: the FE Sobol table written by ``targetmotion sobol`` and the one-at-a-time
campaign (design ``oat``). Every number on the page is read from those files.
"""

from __future__ import annotations

import base64
import html
import io
import logging
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fem.io import atomic_write_text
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


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()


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


def _comparison_html(cmp: pd.DataFrame, depth: float) -> str:
    fig = Figure(figsize=(7.5, 3.2))
    ax = fig.add_subplot()
    x = np.arange(len(cmp))
    ax.bar(x - 0.2, cmp["ST_fe"], 0.4, yerr=cmp["ST_fe_conf"], capsize=3, label=f"FE, N={cmp['N_fe'].iloc[0]}")
    ax.bar(x + 0.2, cmp["ST_surrogate"], 0.4, yerr=cmp["ST_surrogate_conf"], capsize=3,
           label=f"surrogate, N={cmp['N_surrogate'].iloc[0]}")
    ax.set_xticks(x, [LABELS.get(n, n) for n in cmp["parameter"]], rotation=25, ha="right", fontsize="small")
    ax.set_ylabel(f"total index ST at {depth:g} mm")
    ax.legend(frameon=False)
    png = _png(fig)
    rows = "".join(
        f"<tr><td>{html.escape(r.parameter)}</td><td>{r.S1_fe:.3f} &plusmn; {r.S1_fe_conf:.3f}</td>"
        f"<td>{r.S1_surrogate:.3f} &plusmn; {r.S1_surrogate_conf:.3f}</td><td>{r.ST_fe:.3f} &plusmn; {r.ST_fe_conf:.3f}</td>"
        f"<td>{r.ST_surrogate:.3f} &plusmn; {r.ST_surrogate_conf:.3f}</td><td>{'yes' if r.S1_agree and r.ST_agree else 'NO'}</td></tr>"
        for r in cmp.itertuples()
    )
    n_agree = int((cmp["S1_agree"] & cmp["ST_agree"]).sum())
    return (f"<h2>FE against the surrogate</h2><p>The surrogate's indices come from {cmp['N_surrogate'].iloc[0]} base samples "
            f"(predictions), the FE's from {cmp['N_fe'].iloc[0]} (full FE runs). For {n_agree} of {len(cmp)} parameters both "
            "indices agree within the sum of their interval half-widths.</p>"
            f'<img src="data:image/png;base64,{png}"><table border="1" cellspacing="0"><tr><th>parameter</th><th>S1 FE</th>'
            f"<th>S1 surrogate</th><th>ST FE</th><th>ST surrogate</th><th>agree</th></tr>{rows}</table>")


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
    bars = _png(fig)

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
    oat_png = _png(fig)

    conv = sobol[sobol["depth_mm"] == depth]
    fig = Figure(figsize=(7.5, 3.2))
    ax = fig.add_subplot()
    for name, g in conv.groupby("parameter"):
        ax.errorbar(g["N"], g["ST"], yerr=g["ST_conf"], marker="o", capsize=2, label=LABELS.get(name, name))
    ax.set_xscale("log", base=2)
    ax.set_xlabel("Saltelli base sample N")
    ax.set_ylabel("total index ST")
    ax.legend(fontsize="x-small", frameon=False, ncol=2)
    conv_png = _png(fig)

    ranked = at.sort_values("ST", ascending=False)
    important = [LABELS.get(n, n) for n, r in ranked.iterrows() if r["ST"] - r["ST_conf"] > 0.05]
    minor = [LABELS.get(n, n) for n, r in ranked.iterrows() if r["ST"] + r["ST_conf"] < 0.05]
    summary = (
        f"At {depth:g} mm indentation, {', '.join(important) or 'no parameter'} "
        f"{'dominate' if len(important) > 1 else 'dominates'} the variance of target motion over the Table I ranges; "
        f"{', '.join(minor) or 'none'} matter little (total index below 0.05 with its interval). For pre-operative "
        "planning, the first group must be measured (elastography, imaging) before the prediction can be trusted."
    )
    rows = "".join(
        f"<tr><td>{html.escape(r.parameter)}</td><td>{r.from_value:g} &rarr; {r.to_value:g}</td><td>{r.ours_pct:+.0f} %</td>"
        f"<td>{r.paper_pct:+.0f} %</td><td>{'yes' if r.same_sign else 'NO'}</td></tr>"
        for r in changes.itertuples()
    )
    table = at[["S1", "S1_conf", "ST", "ST_conf"]].to_html(float_format=lambda v: f"{v:.3f}")
    comparison = "" if surrogate_sobol is None else _comparison_html(surrogate_comparison(sobol, surrogate_sobol, depth), depth)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}} td,th{{padding:2px 8px}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{html.escape(summary)}</p>
<h2>Sobol indices (SALib, 95 % bootstrap half-widths)</h2><img src="data:image/png;base64,{bars}">{table}
<h2>Convergence of the total indices with N</h2><img src="data:image/png;base64,{conv_png}">
<h2>One at a time around the baseline (the paper's Fig. 9)</h2><img src="data:image/png;base64,{oat_png}">
<table border="1" cellspacing="0"><tr><th>parameter</th><th>change</th><th>ours</th><th>paper</th><th>same sign</th></tr>{rows}</table>
{comparison}
</body></html>"""
    path = Path(out) / "index.html"
    atomic_write_text(path, page)
    return path
