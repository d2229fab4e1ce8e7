"""The comparison's figures (the paper's Fig. 8, residuals by group, a residual map), HTML report and MLflow run."""

from __future__ import annotations

import io
import logging
import re
from pathlib import Path

import numpy as np

from fem.io import atomic_write_bytes, atomic_write_text, dumps_json
from validation.compare import Comparison
from validation.measurements import spreadsheet_safe

logger = logging.getLogger(__name__)


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def figures(c: Comparison, out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = c.points[c.points["model"] != "failed"].copy()
    pts["case"] = pts["geometry"] + "/" + pts["support"]
    made: dict[str, Path] = {}
    # Fig. 8: measured (mean +/- sd) against indentation per case, the model's curves dashed; the force beside.
    cases = list(dict.fromkeys(pts["case"]))
    final = pts if "time_s" not in pts else pts.loc[pts.groupby("condition")["time_s"].idxmax()]
    made["fig8"] = _save(_against_indentation(c, final, cases, "measured_mm", "sd_mm", "u_mm", "verdict", None,
                                              "target motion (mm)"), out / "fig8_measured_vs_predicted.png")
    if "measured_force_n" in pts:
        made["force"] = _save(_against_indentation(c, final, cases, "measured_force_n", "sd_force_n", "u_force_n",
                                                   "force_verdict", "force_n", "indentor force (N)"),
                              out / "force_measured_vs_predicted.png")
    # Residuals (z) by group: one panel per family of groups, a family that splits the points exactly as an earlier
    # one does (the case and the geometry, with one support per geometry) left out as redundant.
    from validation.compare import _groups

    groups = _groups(pts)
    panels, seen = [], set()
    for fam in (dict.fromkeys(c.groups["family"]) if not c.groups.empty else []):
        members = [(lab, m) for f, lab, m in groups if f == fam]
        split = frozenset(frozenset(np.flatnonzero(np.asarray(m))) for _, m in members)
        if split not in seen:
            seen.add(split)
            panels.append((fam, members))
    if panels:
        ncols = min(3, len(panels))
        nrows = -(-len(panels) // ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.4 * ncols, 3.3 * nrows), squeeze=False, constrained_layout=True)
        for ax, (fam, members) in zip(axes.ravel(), panels):
            for i, (lab, m) in enumerate(members):
                z = pts.loc[m, "z"].to_numpy()
                ax.scatter(np.full(z.size, i) + np.linspace(-0.15, 0.15, z.size), z, s=14)
            for sign in (1, -1):
                ax.axhline(sign * c.overall["critical_z"], color="tab:red", lw=0.8, ls=":")
            ax.axhline(0, color="0.5", lw=0.6)
            ax.set_xticks(range(len(members)), [lab for lab, _ in members], rotation=30, ha="right", fontsize=7)
            ax.set_title(f"by {fam}", fontsize="medium")
            ax.set_ylabel("error / uncertainty (z)")
        for ax in axes.ravel()[len(panels):]:
            ax.set_visible(False)
        made["residuals"] = _save(fig, out / "residuals_by_group.png")
    # Residual map over the condition space: indentation against case, coloured by z.
    fig, ax = plt.subplots(figsize=(6, 3.2), constrained_layout=True)
    y = pts["case"].map({k: i for i, k in enumerate(cases)})
    lim = max(float(np.nanmax(np.abs(pts["z"]))), c.overall["critical_z"])
    sc = ax.scatter(pts["model_depth_mm"], y + 0.08 * (pts["n"] - pts["n"].mean()), c=pts["z"], cmap="coolwarm",
                    vmin=-lim, vmax=lim, s=40, edgecolors="k", linewidths=0.3)
    ax.set_yticks(range(len(cases)), cases)
    ax.set_xlabel("indentation at the measurement (mm)")
    fig.colorbar(sc, ax=ax, label="z = error / uncertainty")
    made["map"] = _save(fig, out / "residual_map.png")
    return made


def _against_indentation(c: Comparison, rows_all, cases: list[str], measured: str, sd: str, u: str, verdict: str,
                         curve_column: str | None, ylabel: str):
    """Per case, the measured means (+/- sd, the uncertainty where one repeat) against indentation, red where
    they deviate, over the model's curves (``curve_column``; ``None``: the motion of the points' kind)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(cases), figsize=(4.2 * len(cases), 3.6), squeeze=False, constrained_layout=True)
    for ax, case in zip(axes[0], cases):
        rows = rows_all[rows_all["case"] == case]
        for pid, g in rows.groupby("phantom_id"):
            curve = c.curves.get(pid)
            if curve is not None:
                column = curve_column or ("target_motion_3d_mm" if (g["motion_kind"] == "3d").all() else "target_motion_mm")
                ax.plot(curve.indentation_mm, curve.columns[column], "--", color="0.3", lw=1.2)
        colours = np.where(rows[verdict] == "deviates", "tab:red", "tab:blue")
        ax.errorbar(rows["indentation_mm"], rows[measured], yerr=rows[sd].fillna(rows[u]), fmt="none", ecolor="0.4", capsize=3)
        ax.scatter(rows["indentation_mm"], rows[measured], c=colours, zorder=3, s=28)
        ax.set_title(case)
        ax.set_xlabel("indentation (mm)")
        ax.set_ylabel(ylabel)
    axes[0][0].plot([], [], "--", color="0.3", label=f"model ({c.overall['model']})")
    axes[0][0].scatter([], [], c="tab:blue", label="measured (mean +/- sd)")
    axes[0][0].scatter([], [], c="tab:red", label="deviates")
    axes[0][0].legend(fontsize=7, loc="upper left")
    return fig


HEADINGS = {
    "fig8": ("Measured and predicted target motion (the paper's Fig. 8)",
             "Per case: the measured means with their standard deviation (red where they deviate beyond the uncertainty) "
             "over the model's curves (dashed)."),
    "force": ("Measured and predicted indentor force", "As above, for the force."),
    "residuals": ("Errors by group, in units of their uncertainty",
                  "Each point is one measurement's z = error / uncertainty, grouped as the lack-of-fit tests group them; "
                  "dotted: the critical |z|."),
    "map": ("Where in the conditions the errors lie", "Each measurement at its indentation and case, coloured by z."),
}
"""Each figure's heading and caption on the report page."""


def write_report(c: Comparison, out: str | Path, title: str = "Model against measurements") -> dict[str, Path]:
    """Figures, tables (CSV, JSON) and ``index.html`` under ``out``, each written atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    made = figures(c, out)
    made["points"] = atomic_write_text(out / "points.csv", spreadsheet_safe(c.points).to_csv(index=False))
    made["groups"] = atomic_write_text(out / "groups.csv", spreadsheet_safe(c.groups).to_csv(index=False))
    made["json"] = atomic_write_text(out / "comparison.json", dumps_json(c.to_dict(), indent=1) + "\n")
    from fem.pages import write_page

    shown = [{"heading": HEADINGS[k][0], "caption": HEADINGS[k][1], "src": p.name} for k, p in made.items()
             if p.suffix == ".png" and k in HEADINGS]
    fmt = lambda v: f"{v:.4g}"  # noqa: E731
    made["html"] = write_page(out / "index.html", "compare.html", title=title, summary=c.summary(), fails=c.where_it_fails(),
                              figures=shown, groups=c.groups.to_html(index=False, float_format=fmt),
                              points=c.points.drop(columns=["phantom_id"]).to_html(index=False, float_format=fmt))
    return made


def _metric_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_./ -]", "_", text).replace(" ", "_")


def log_comparison(c: Comparison, made: dict[str, Path], experiment_name: str = "validation", run_name: str = "compare",
                   step: int = 0) -> str:
    """One MLflow run: the model configuration and data hash, RMSE overall and per group, the report's files."""
    import mlflow

    from sampling.tracking import experiment

    exp = experiment(experiment_name)
    with mlflow.start_run(experiment_id=exp, run_name=run_name) as run:
        mlflow.log_params({"model_config": dumps_json(c.config)[:500], "data_hash": c.data_hash,
                           "model": c.overall["model"], "points": c.overall["points"]})
        metrics = {"rmse_mm": c.overall["rmse_mm"], "mean_rel_error": c.overall["mean_rel_error"],
                   "deviating_points": c.overall["deviating"]}
        lof = c.overall["lack_of_fit"]
        if lof.get("tested"):
            metrics.update(lof_F=lof["F"], lof_p_value=lof["p_value"], systematic_mm=lof["systematic_mm"])
        if "force" in c.overall:
            f = c.overall["force"]
            metrics.update(force_rmse_n=f["rmse_n"], force_mean_rel_error=f["mean_rel_error"], force_deviating_points=f["deviating"])
            if f["lack_of_fit"]["tested"]:
                metrics.update(force_lof_F=f["lack_of_fit"]["F"], force_lof_p_value=f["lack_of_fit"]["p_value"])
        for _, g in c.groups.iterrows():
            metrics[_metric_name(f"rmse_mm.{g['family']}.{g['group']}")] = g["rmse_mm"]
        mlflow.log_metrics(metrics, step=step)
        for path in made.values():
            mlflow.log_artifact(str(path))
        return run.info.run_id


def error_by_version(experiment_name: str, data_hash: str, out: str | Path) -> Path | None:
    """The error falling from model version to version: every ``compare`` run of this data in the MLflow
    experiment, overall RMSE and per case against the step (the latest run of each step). ``None`` when
    there is one version only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    exp = client.get_experiment_by_name(experiment_name)
    if exp is None:
        return None
    runs = client.search_runs([exp.experiment_id], filter_string=f"params.data_hash = '{data_hash}'",
                              order_by=["attributes.start_time ASC"])
    by_step: dict[int, dict[str, float]] = {}
    for run in runs:
        history = client.get_metric_history(run.info.run_id, "rmse_mm")
        if not history:
            continue
        step = int(history[-1].step)
        by_step[step] = {k: v for k, v in run.data.metrics.items() if k == "rmse_mm" or k.startswith("rmse_mm.case.")}
    if len(by_step) < 2:
        return None
    steps = sorted(by_step)
    fig, ax = plt.subplots(figsize=(6.0, 3.8), constrained_layout=True)
    keys = sorted({k for m in by_step.values() for k in m}, key=lambda k: (k != "rmse_mm", k))
    for k in keys:
        ax.plot(steps, [by_step[s].get(k, np.nan) * 1e3 for s in steps], "o-" if k == "rmse_mm" else "s--",
                lw=2.2 if k == "rmse_mm" else 1.0, label="overall" if k == "rmse_mm" else k.removeprefix("rmse_mm.case."))
    ax.set_xticks(steps)
    ax.set_xlabel("model version (compare --step)")
    ax.set_ylabel("RMS error (µm)")
    ax.set_yscale("log")
    ax.set_title("Error by model version")
    ax.legend(fontsize=8)
    return _save(fig, Path(out) / "error_by_version.png")
