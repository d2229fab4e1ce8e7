"""Accuracy and coverage of a surrogate on FE campaigns it never saw, overall, per case and per depth."""

from __future__ import annotations

import io
import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from fem.io import atomic_write_bytes
from surrogate.model import Surrogate

logger = logging.getLogger(__name__)


def case_names(df: pd.DataFrame) -> pd.Series:
    return df["geometry"].astype(str) + "_" + df["support"].astype(str)


def predictions(model: Surrogate, table: pd.DataFrame) -> pd.DataFrame:
    """The campaign rows with the surrogate's prediction, interval and errors beside the FE values."""
    df = table[table["status"] == "ok"].reset_index(drop=True)
    p = model.predict_columns({c: df[c].to_numpy() for c in df.columns})
    out = df[["key", "geometry", "support", "indentation_mm", "target_motion_mm", "force_n", "target_u_mm", "target_v_mm"]].copy()
    out["case"] = case_names(df)
    out["pred_motion_mm"] = p.motion_mm
    out["pred_lo_mm"], out["pred_hi_mm"] = p.motion_lo_mm, p.motion_hi_mm
    out["pred_force_n"] = p.force_n
    out["abs_error_mm"] = np.abs(p.motion_mm - out["target_motion_mm"])
    out["rel_error"] = out["abs_error_mm"] / out["target_motion_mm"]
    out["force_rel_error"] = np.abs(p.force_n / out["force_n"] - 1.0)
    out["covered"] = (out["target_motion_mm"] >= p.motion_lo_mm) & (out["target_motion_mm"] <= p.motion_hi_mm)
    out["extrapolating"] = p.extrapolating
    for c in df.columns:  # the inputs, for the error-against-input figure
        if c in ("skin_thickness_mm", "skin_modulus_mpa", "target_modulus_mpa", "target_diameter_mm", "target_depth_mm", "offset_mm"):
            out[c] = df[c]
    return out


def _summary(p: pd.DataFrame) -> dict[str, float]:
    return {
        "rows": int(len(p)),
        "runs": int(p["key"].nunique()),
        "median_rel_error": float(p["rel_error"].median()),
        "p95_rel_error": float(p["rel_error"].quantile(0.95)),
        "max_rel_error": float(p["rel_error"].max()),
        "median_abs_error_mm": float(p["abs_error_mm"].median()),
        "p95_abs_error_mm": float(p["abs_error_mm"].quantile(0.95)),
        "max_abs_error_mm": float(p["abs_error_mm"].max()),
        "coverage_90": float(p["covered"].mean()),
        "force_median_rel_error": float(p["force_rel_error"].median()),
        "force_p95_rel_error": float(p["force_rel_error"].quantile(0.95)),
        "extrapolating_rows": int(p["extrapolating"].sum()),
    }


def metrics(p: pd.DataFrame) -> dict:
    """Overall, per case, and per case and depth."""
    out = {"overall": _summary(p), "per_case": {}, "per_depth": {}}
    for case, g in p.groupby("case"):
        out["per_case"][case] = _summary(g)
        out["per_depth"][case] = {f"{d:g}": _summary(gd) for d, gd in g.groupby(g["indentation_mm"].round(6))}
    return out


def _save(fig: Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=130, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


CASE_TITLES = {"cube_full": "cube, full support", "cube_partial": "cube, partial support",
               "hemisphere_full": "hemisphere, full support", "hemisphere_partial": "hemisphere, partial support"}
INPUT_LABELS = {"skin_thickness_mm": "skin thickness (mm)", "skin_modulus_mpa": "skin modulus (MPa)",
                "target_modulus_mpa": "target modulus (MPa)", "target_diameter_mm": "target diameter (mm)",
                "target_depth_mm": "target depth (mm)", "offset_mm": "lateral target offset (mm)",
                "indentation_mm": "indentation (mm)"}


def figures(p: pd.DataFrame, out: Path) -> dict[str, Path]:
    """Residuals against the FE value and their distribution per case, relative error against each input (coloured
    by case), and coverage by case and depth."""
    out = Path(out)
    paths = {}
    cases = list(dict.fromkeys(p["case"]))
    colour = {c: f"C{i}" for i, c in enumerate(cases)}
    # Residuals, not parity: at 0.1 % error every point of a parity plot sits on its line.
    fig = Figure(figsize=(10, 4.0), constrained_layout=True)
    ax, bx = fig.subplots(1, 2)
    for case, g in p.groupby("case"):
        ax.scatter(g["target_motion_mm"], 1e3 * (g["pred_motion_mm"] - g["target_motion_mm"]), s=3, alpha=0.35,
                   color=colour[case], label=CASE_TITLES.get(case, case), rasterized=True)
        err = np.sort(100 * g["rel_error"].to_numpy())
        bx.plot(err, np.arange(1, err.size + 1) / err.size, color=colour[case],
                label=f"{CASE_TITLES.get(case, case)}: p95 {np.quantile(err, 0.95):.2f} %")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("FE target motion (mm)")
    ax.set_ylabel("surrogate - FE (µm)")
    ax.set_title("error of each test row", fontsize="medium")
    ax.legend(fontsize="x-small", markerscale=4, frameon=False)
    bx.set_xscale("log")
    bx.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bx.axhline(0.95, color="0.5", lw=0.6, ls=":")
    bx.set_xlabel("relative error of target motion (%, log scale)")
    bx.set_ylabel("fraction of test rows at or below")
    bx.set_title("distribution per case", fontsize="medium")
    bx.legend(fontsize="x-small", frameon=False, loc="upper left")
    paths["residuals"] = _save(fig, out / "residuals.png")

    inputs = [c for c in INPUT_LABELS if c in p]
    fig = Figure(figsize=(12, 5.6), constrained_layout=True)
    axes = fig.subplots(2, 4, sharey=True).ravel()
    for ax, c in zip(axes, inputs):
        for case, g in p.groupby("case"):
            ax.scatter(g[c], 100 * g["rel_error"], s=2, alpha=0.3, color=colour[case], rasterized=True,
                       label=CASE_TITLES.get(case, case))
        ax.set_xlabel(INPUT_LABELS[c], fontsize="small")
        ax.set_yscale("log")
        if c.endswith("modulus_mpa"):
            ax.set_xscale("log")
    for ax in axes[::4]:
        ax.set_ylabel("relative error (%)", fontsize="small")
    for ax in axes[len(inputs):]:
        ax.set_visible(False)
    axes[0].legend(fontsize="x-small", markerscale=4, frameon=False)
    paths["error_vs_inputs"] = _save(fig, out / "error_vs_inputs.png")

    fig = Figure(figsize=(6, 3.4))
    ax = fig.add_subplot()
    for case, g in p.groupby("case"):
        cov = g.groupby(g["indentation_mm"].round(6))["covered"].mean()
        ax.plot(cov.index, 100 * cov.values, marker="o", ms=3, label=CASE_TITLES.get(case, case), color=colour[case])
    ax.axhspan(85, 95, color="green", alpha=0.1, label="85-95 %")
    ax.axhline(90, color="k", lw=0.6)
    ax.set_xlabel("indentation (mm)")
    ax.set_ylabel("coverage of the 90 % interval (%)")
    ax.set_ylim(50, 100)
    ax.legend(fontsize="x-small", frameon=False)
    paths["coverage"] = _save(fig, out / "coverage.png")
    return paths


def evaluate(model: Surrogate, tables: Mapping[str, pd.DataFrame]) -> tuple[dict, pd.DataFrame]:
    """Metrics of ``model`` on the named campaign tables, and the per-row predictions."""
    if not tables:
        raise ValueError("evaluate: no test campaign given")
    p = pd.concat([predictions(model, t).assign(campaign=name) for name, t in tables.items()], ignore_index=True)
    return metrics(p), p
