"""Model against measurements: per-condition errors, a lack-of-fit test, and where the model fails.

A *point* is one condition (and one time, for time series) with its repeats. Per point: the replicate
mean and standard deviation, the prediction, the error ``e = predicted - measured``, the relative error,
and ``z = e / u``, with ``u`` the standard uncertainty of the mean: the pooled replicate standard
deviation (the pure error of all points, more stable than each point's own two degrees of freedom)
over ``sqrt(n)``, or where there are no repeats the stated ``sigma_mm`` (per row, or ``sigma_mm=`` here).
A point *deviates* when ``|z|`` exceeds Student's t at 97.5 % on the pure error's degrees of freedom.

The lack-of-fit test is the classical F test of regression with replicates: the mean square of the
point means about the predictions (``sum n_i (ybar_i - p_i)^2 / m``, no parameter fitted) against the
pure-error mean square (``sum (y_ij - ybar_i)^2 / (N - m)``). A significant F says the model's errors are
larger than the noise can explain: a systematic error, whose size ``sqrt(max(0, MS_lof - MS_pe) / nbar)``
is reported. Groups (geometry, support, case, indentation range, case x indentation, time phase,
parameter ranges) are tested by ``sum z^2`` over their points (against F(k, df_pe) when the z's use the
pooled variance, chi^2(k) with stated uncertainties), with Holm's correction over all groups, and ranked.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from fem.params import PhantomParams
from validation.measurements import MeasurementError
from validation.predict import Curve, Predictor, predict_points

PARAMETER_COLUMNS = ("skin_thickness_mm", "skin_modulus_mpa", "gel_modulus_kpa", "target_modulus_mpa",
                     "target_diameter_mm", "target_depth_mm", "offset_mm", "indentor_diameter_mm",
                     "support_removed_fraction")
ALPHA = 0.05


def data_hash(df: pd.DataFrame) -> str:
    return hashlib.sha256(pd.util.hash_pandas_object(df, index=False).values.tobytes()).hexdigest()[:16]


def phantoms_of(df: pd.DataFrame, base: PhantomParams | None = None) -> tuple[pd.Series, dict[str, PhantomParams]]:
    """Each row's phantom id and the phantoms: ``base`` with the row's geometry, support and parameter columns."""
    base = base or PhantomParams()
    cols = ["geometry", "support", *[c for c in PARAMETER_COLUMNS if c in df.columns]]
    ids = pd.Series(index=df.index, dtype=object)
    phantoms: dict[str, PhantomParams] = {}
    for values, rows in df.groupby(cols, sort=False, dropna=False):
        fields = {c: v for c, v in zip(cols, values if isinstance(values, tuple) else (values,))
                  if not (isinstance(v, float) and math.isnan(v))}
        if "target_depth_mm" not in fields and fields["geometry"] != base.geometry:
            from fem.params import DEFAULT_TARGET_DEPTH_MM

            fields["target_depth_mm"] = DEFAULT_TARGET_DEPTH_MM[fields["geometry"]]
        condition = rows["condition"].iloc[0]
        try:
            params = PhantomParams.from_dict({**base.to_dict(), **fields})
        except (ValueError, TypeError) as exc:
            raise MeasurementError(f"condition {condition!r} (row {int(rows.index[0]) + 2}): the model cannot run it: {exc}") from None
        pid = hashlib.sha256(params.to_json(sort_keys=True).encode()).hexdigest()[:12]
        phantoms[pid] = params
        ids.loc[rows.index] = pid
    return ids, phantoms


def measurement_points(df: pd.DataFrame, base: PhantomParams | None = None, sigma_mm: float | None = None
                       ) -> tuple[pd.DataFrame, dict[str, PhantomParams], list[str]]:
    """One row per point (condition, time) with the replicate statistics, and the notes on limitations."""
    notes: list[str] = []
    df = df.copy()
    if "motion_kind" not in df:
        df["motion_kind"] = "inplane"
    df["phantom_id"], phantoms = phantoms_of(df, base)
    keys = ["condition", "time_s"] if "time_s" in df else ["condition"]
    for cond, rows in df.groupby("condition", sort=False):
        for col in ("geometry", "support", "phantom_id", "indentation_mm", "motion_kind"):
            if rows[col].nunique() > 1:
                raise MeasurementError(f"condition {cond!r}: column {col} differs between its rows "
                                       f"({', '.join(map(str, rows[col].unique()[:3]))}); one condition is one set-up")
    dup = df.duplicated(subset=[*keys, "repeat"], keep=False)
    if dup.any():
        row = int(np.flatnonzero(dup.to_numpy())[0]) + 2
        raise MeasurementError(f"row {row}: condition {df.loc[dup, 'condition'].iloc[0]!r} has repeat "
                               f"{df.loc[dup, 'repeat'].iloc[0]} twice")
    agg = {"geometry": "first", "support": "first", "indentation_mm": "first", "motion_kind": "first",
           "phantom_id": "first", "target_motion_mm": ["mean", "std", "count"]}
    if "sigma_mm" in df:
        agg["sigma_mm"] = lambda s: float(np.sqrt(np.mean(np.square(s))))
    if "indentation_speed_mm_s" in df:
        agg["indentation_speed_mm_s"] = "first"
    pts = df.groupby(keys, sort=False).agg(agg)
    pts.columns = [c if isinstance(c, str) else (c[0] if c[1] in ("first", "<lambda>", "<lambda_0>") else f"{c[0]}_{c[1]}")
                   for c in pts.columns]
    pts = pts.rename(columns={"target_motion_mm_mean": "measured_mm", "target_motion_mm_std": "sd_mm",
                              "target_motion_mm_count": "n"}).reset_index()
    for c in PARAMETER_COLUMNS:
        if c in df:
            pts[c] = df.groupby(keys, sort=False)[c].first().to_numpy()
    # The depth the model is read at: the indentor's position at that time (it moves at the stated speed).
    depth = pts["indentation_mm"].to_numpy(float)
    if "time_s" in pts:
        speed = pts["indentation_speed_mm_s"].to_numpy(float) if "indentation_speed_mm_s" in pts else np.full(len(pts), 2.0)
        if "indentation_speed_mm_s" not in pts:
            notes.append("time series without indentation_speed_mm_s: the paper's 2.0 mm/s is assumed")
        depth = np.minimum(depth, speed * pts["time_s"].to_numpy(float))
        notes.append("quasi-static model: a time's prediction is the model at the indentor's position then "
                     "(relaxation during the hold needs the viscoelastic effect)")
    pts["model_depth_mm"] = depth
    # Uncertainty of each point's mean.
    replicated = pts["n"] >= 2
    ss_pe = float(((df["target_motion_mm"] - df.groupby(keys, sort=False)["target_motion_mm"].transform("mean")) ** 2).sum())
    df_pe = int((pts["n"] - 1).sum())
    pooled = math.sqrt(ss_pe / df_pe) if df_pe > 0 else float("nan")
    u = pd.Series(np.nan, index=pts.index)
    if df_pe > 0:
        u[replicated] = pooled / np.sqrt(pts.loc[replicated, "n"])
    stated = pts["sigma_mm"] if "sigma_mm" in pts else pd.Series(sigma_mm, index=pts.index, dtype=float)
    single = ~replicated
    if single.any():
        if stated[single].isna().any():
            first = pts.loc[single & stated.isna(), "condition"].iloc[0]
            raise MeasurementError(f"condition {first!r} has one repeat only and no sigma_mm: its uncertainty is "
                                   "unknown; give a sigma_mm column or --sigma-mm")
        u[single] = stated[single] / np.sqrt(pts.loc[single, "n"])
        notes.append(f"{int(single.sum())} point(s) with one repeat: their uncertainty is the stated sigma_mm, "
                     "and they take no part in the lack-of-fit test")
    pts["u_mm"] = u
    pts.attrs.update(ss_pe=ss_pe, df_pe=df_pe, pooled_sd_mm=pooled)
    if "force_n" in df:
        _force_statistics(df, pts, keys, notes)
    return pts, phantoms, notes


def _force_statistics(df: pd.DataFrame, pts: pd.DataFrame, keys: list[str], notes: list[str]) -> None:
    """The indentor force's replicate mean, sd and uncertainty of the mean (its own pooled replicate sd) on
    ``pts`` (``measured_force_n``, ``sd_force_n``, ``u_force_n``); without repeats it has no uncertainty to be
    weighed by, and is left out with a note."""
    grouped = df.groupby(keys, sort=False)["force_n"]
    pts["measured_force_n"] = grouped.mean().to_numpy()
    pts["sd_force_n"] = grouped.std().to_numpy()
    force_dev = df["force_n"] - grouped.transform("mean")
    ss = float((force_dev**2).sum())
    dof = int(pts.attrs["df_pe"])
    pooled = math.sqrt(ss / dof) if dof > 0 else float("nan")
    median = float(df["force_n"].median())
    if median < 0:
        raise MeasurementError(f"force_n: the median force is {median:g} N; the indentor's force is positive in compression "
                               "(as the model reports it): flip the sign of the column")
    # The repeat's indentor position moves motion and force together: their replicate errors correlate.
    motion_dev = df["target_motion_mm"] - df.groupby(keys, sort=False)["target_motion_mm"].transform("mean")
    scale = pts.attrs["pooled_sd_mm"] * pooled
    rho = float((motion_dev * force_dev).sum() / dof / scale) if dof > 0 and scale > 0 else 0.0
    if not (dof > 0 and pooled > 0):
        notes.append("force_n without repeats (or with identical repeats): its uncertainty is unknown; the force is "
                     "reported but not weighed in any test")
        pts["u_force_n"] = np.nan
    else:
        pts["u_force_n"] = pooled / np.sqrt(pts["n"].to_numpy(float))
    pts.attrs.update(force_ss_pe=ss, force_pooled_sd_n=pooled, motion_force_correlation=float(np.clip(rho, -0.99, 0.99)))


def _groups(pts: pd.DataFrame) -> list[tuple[str, str, pd.Series]]:
    """(family, label, mask) of every group to test."""
    out: list[tuple[str, str, pd.Series]] = []
    case = pts["geometry"] + "/" + pts["support"]
    for family, col in (("geometry", pts["geometry"]), ("support", pts["support"]), ("case", case)):
        if col.nunique() > 1 or family == "case":
            out += [(family, str(v), col == v) for v in col.unique()]
    depth = pts["indentation_mm"]
    levels = np.sort(depth.unique())
    if len(levels) <= 6:
        out += [("indentation", f"{v:g} mm", depth == v) for v in levels]
        if case.nunique() > 1 and len(levels) > 1:  # the cells: where exactly
            out += [("case x indentation", f"{k} at {v:g} mm", (case == k) & (depth == v)) for k in case.unique() for v in levels]
    else:
        edges = np.quantile(depth, [0, 1 / 3, 2 / 3, 1])
        for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            upper = (depth <= hi) if i == len(edges) - 2 else (depth < hi)
            out.append(("indentation", f"{lo:g}-{hi:g} mm", (depth >= lo) & upper))
    if "time_s" in pts:
        loading = pts["model_depth_mm"] < pts["indentation_mm"] - 1e-9
        out += [("time", "loading", loading), ("time", "hold", ~loading)]
    for c in PARAMETER_COLUMNS:
        if c in pts and pts[c].nunique() > 1:
            med = float(pts[c].median())
            out += [("parameter", f"{c} <= {med:g}", pts[c] <= med), ("parameter", f"{c} > {med:g}", pts[c] > med)]
    return [(f, lab, m) for f, lab, m in out if m.any()]


def fit_p_value(chi2: float, dof: int, df_pe: int, pooled: bool = True) -> float:
    """P-value of ``chi2 = sum z^2`` over ``dof`` degrees of freedom: F(dof, df_pe) when the z's use the
    pooled replicate variance (its own uncertainty counts), chi^2(dof) when they use stated uncertainties."""
    if pooled and df_pe > 0:
        return float(stats.f.sf(chi2 / dof, dof, df_pe))
    return float(stats.chi2.sf(chi2, dof))


def holm(p: np.ndarray) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values."""
    order = np.argsort(p)
    adj = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adj[i] = running
    return adj


def group_table(ok: pd.DataFrame, df_pe: int) -> pd.DataFrame:
    """Every group's errors and its test (``sum z^2``, Holm-adjusted), significant ones first, worst first.
    ``ok`` holds the points that ran, with ``error_mm``, ``z``, ``measured_mm`` and ``predicted_mm``."""
    rows = []
    groups = _groups(ok)
    for family, label, mask in groups:
        g = ok[mask]
        chi2 = float((g["z"] ** 2).sum())
        rows.append({"family": family, "group": label, "points": len(g),
                     "rmse_mm": float(np.sqrt(np.mean(g["error_mm"] ** 2))), "bias_mm": float(g["error_mm"].mean()),
                     "bias_rel": float(g["error_mm"].sum() / g["measured_mm"].sum()) if g["measured_mm"].sum() > 0 else float("nan"),
                     "mean_measured_mm": float(g["measured_mm"].mean()), "mean_predicted_mm": float(g["predicted_mm"].mean()),
                     "mean_z": float(g["z"].mean()), "chi2_per_point": chi2 / len(g),
                     "p_value": fit_p_value(chi2, len(g), df_pe, bool((g["n"] >= 2).all()))})
    table = pd.DataFrame(rows)
    if not table.empty:
        table["p_holm"] = holm(table["p_value"].to_numpy())
        table["significant"] = table["p_holm"] < ALPHA
        table = table.sort_values(["significant", "p_holm", "chi2_per_point"], ascending=[False, True, False]).reset_index(drop=True)
    return table


def _lack_of_fit(n: pd.Series, error: pd.Series, ss_pe: float, df_pe: int, unit: str) -> dict[str, Any]:
    """The F test of the replicated points' means about the predictions (``error``, ``n`` repeats each)
    against the pure error ``ss_pe`` on ``df_pe``, and the systematic error's size, in ``unit``."""
    ss_lof, df_lof = float((n * error**2).sum()), len(n)
    ms_pe = ss_pe / df_pe
    F = (ss_lof / df_lof) / ms_pe if ms_pe > 0 else float("inf")
    p = float(stats.f.sf(F, df_lof, df_pe))
    return {"tested": True, "F": F, "df_lof": df_lof, "df_pe": df_pe, "p_value": p, "significant": p < ALPHA,
            f"pure_error_sd_{unit}": math.sqrt(ms_pe),
            f"systematic_{unit}": math.sqrt(max(0.0, ss_lof / df_lof - ms_pe) / float(n.mean()))}


def _force_comparison(pts: pd.DataFrame, ran: pd.Series, crit: float) -> dict[str, Any]:
    """The indentor force's errors (columns ``force_error_n``, ``force_rel_error``, ``force_z``,
    ``force_verdict`` on ``pts``) and its overall figures, with its own lack-of-fit test."""
    pts["force_error_n"] = pts["predicted_force_n"] - pts["measured_force_n"]
    pts["force_rel_error"] = pts["force_error_n"] / pts["measured_force_n"].where(pts["measured_force_n"].abs() > 0)
    pts["force_z"] = pts["force_error_n"] / pts["u_force_n"]
    weighed = ran & pts["u_force_n"].notna()
    pts["force_verdict"] = np.where(~ran, "not run", np.where(~weighed, "not weighed",
                                    np.where(pts["force_z"].abs() > crit, "deviates", "agrees")))
    ok = pts[ran]
    out: dict[str, Any] = {"rmse_n": float(np.sqrt(np.mean(ok["force_error_n"] ** 2))),
                           "mean_rel_error": float(ok["force_rel_error"].abs().mean()),
                           "pooled_sd_n": pts.attrs["force_pooled_sd_n"],
                           "deviating": int((pts["force_verdict"] == "deviates").sum())}
    rep = ok[weighed[ran] & (ok["n"] >= 2)]
    df_pe = int(pts.attrs["df_pe"])
    if len(rep) and df_pe > 0 and pts.attrs["force_ss_pe"] > 0:
        out["lack_of_fit"] = _lack_of_fit(rep["n"], rep["force_error_n"], pts.attrs["force_ss_pe"], df_pe, "n")
    else:
        out["lack_of_fit"] = {"tested": False, "reason": "no replicated force"}
    return out


@dataclass
class Comparison:
    points: pd.DataFrame
    overall: dict[str, Any]
    groups: pd.DataFrame
    notes: list[str]
    curves: dict[str, Curve] = field(default_factory=dict)
    phantoms: dict[str, PhantomParams] = field(default_factory=dict)
    data_hash: str = ""
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def failing(self) -> pd.DataFrame:
        """The significant groups, worst first."""
        return self.groups[self.groups["significant"]]

    def where_it_fails(self) -> list[str]:
        lines = []
        for _, g in self.failing.iterrows():
            lines.append(f"{g['family']} {g['group']}: {g['points']} point(s), predicted {g['mean_predicted_mm']:.3f} vs "
                         f"measured {g['mean_measured_mm']:.3f} mm on average (bias {g['bias_mm']:+.3f} mm, "
                         f"{g['bias_rel']:+.0%}); chi2/k = {g['chi2_per_point']:.1f}, p = {g['p_holm']:.2g} (Holm)")
        return lines

    def to_dict(self) -> dict[str, Any]:
        cols = ["condition", *(["time_s"] if "time_s" in self.points else []), "geometry", "support", "indentation_mm",
                "n", "measured_mm", "sd_mm", "predicted_mm", "error_mm", "rel_error", "u_mm", "z", "verdict", "model", "model_note"]
        if "measured_force_n" in self.points:
            cols += ["measured_force_n", "sd_force_n", "predicted_force_n", "force_error_n", "force_rel_error", "u_force_n",
                     "force_z", "force_verdict"]
        return {
            "overall": self.overall, "notes": self.notes, "where_it_fails": self.where_it_fails(),
            "groups": self.groups.to_dict(orient="records"),
            "points": self.points[cols].to_dict(orient="records"),
            "data_hash": self.data_hash, "config": self.config,
        }

    def summary(self) -> str:
        o = self.overall
        lines = [f"{o['points']} point(s) from {o['conditions']} condition(s), {o['rows']} rows; model: {o['model']}",
                 f"RMSE {o['rmse_mm']:.4f} mm, mean relative error {o['mean_rel_error']:.1%}, "
                 f"{o['deviating']} point(s) deviate beyond the noise"]
        lof = o["lack_of_fit"]
        if lof.get("tested"):
            lines.append(f"lack of fit: F = {lof['F']:.2f} on ({lof['df_lof']}, {lof['df_pe']}), p = {lof['p_value']:.2g}: "
                         + (f"systematic model error of about {lof['systematic_mm']:.4f} mm beside noise of "
                            f"{lof['pure_error_sd_mm']:.4f} mm" if lof["significant"] else "the errors are within the noise"))
        else:
            lines.append(f"lack of fit: not tested ({lof['reason']})")
        if "force" in o:
            f = o["force"]
            lof_f = f["lack_of_fit"]
            lines.append(f"indentor force: RMSE {f['rmse_n']:.4f} N, mean relative error {f['mean_rel_error']:.1%}, "
                         f"{f['deviating']} point(s) deviate" + (
                             f"; lack of fit F = {lof_f['F']:.2f}, p = {lof_f['p_value']:.2g}" if lof_f["tested"] else ""))
        fails = self.where_it_fails()
        lines.append("where it fails:" if fails else "where it fails: no group deviates significantly")
        lines += [f"  {s}" for s in fails]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def compare(df: pd.DataFrame, predictor: Predictor | None = None, base: PhantomParams | None = None,
            sigma_mm: float | None = None) -> Comparison:
    """Compare the measurements in ``df`` (validated) with the model's predictions."""
    from validation.measurements import validate_measurements

    predictor = predictor or Predictor()
    if sigma_mm is not None and not (math.isfinite(sigma_mm) and sigma_mm > 0):
        raise MeasurementError(f"sigma_mm: got {sigma_mm!r}; expected a positive number of mm")
    df = validate_measurements(df)
    pts, phantoms, notes = measurement_points(df, base, sigma_mm)
    pts, curves = predict_points(pts, phantoms, predictor)
    failed = pts["model"] == "failed"
    if failed.any():
        notes += [f"condition {c!r}: {n}; left out of the statistics" for c, n in
                  pts.loc[failed, ["condition", "model_note"]].drop_duplicates().itertuples(index=False)]
    pts["error_mm"] = pts["predicted_mm"] - pts["measured_mm"]
    pts["rel_error"] = pts["error_mm"] / pts["measured_mm"].where(pts["measured_mm"] > 0)
    pts["z"] = pts["error_mm"] / pts["u_mm"]
    df_pe = pts.attrs["df_pe"]
    t_crit = float(stats.t.ppf(1 - ALPHA / 2, df_pe)) if df_pe > 0 else float(stats.norm.ppf(1 - ALPHA / 2))
    # Replicated points use the estimated pooled sd (Student's t), single ones a stated sigma (normal).
    crit = np.where(pts["n"] >= 2, t_crit, float(stats.norm.ppf(1 - ALPHA / 2)))
    pts["verdict"] = np.where(failed, "not run", np.where(pts["z"].abs() > crit, "deviates", "agrees"))
    ok = pts[~failed]
    if ok.empty:
        raise MeasurementError("the model could not run any condition: " + "; ".join(notes))
    # Lack of fit: the replicated points only.
    rep = ok[ok["n"] >= 2]
    if len(rep) >= 1 and df_pe > 0:
        lof = _lack_of_fit(rep["n"], rep["error_mm"], pts.attrs["ss_pe"], df_pe, "mm")
    else:
        lof = {"tested": False, "reason": "no condition has two or more repeats: noise and model error cannot be "
                                          "separated; the verdicts use the stated sigma_mm"}
    table = group_table(ok, df_pe)
    force = _force_comparison(pts, ~failed, t_crit) if "measured_force_n" in pts else None
    sources = sorted(set(ok["model"]))
    overall = {
        "rows": len(df), "conditions": int(df["condition"].nunique()), "points": len(pts),
        "model": " and ".join(sources) + (f" ({predictor.kind})" if predictor.kind == "auto" else ""),
        "rmse_mm": float(np.sqrt(np.mean(ok["error_mm"] ** 2))),
        "mean_rel_error": float(ok["rel_error"].abs().mean()),
        "mean_abs_z": float(ok["z"].abs().mean()), "deviating": int((ok["verdict"] == "deviates").sum()),
        "critical_z": t_crit, "pooled_sd_mm": pts.attrs["pooled_sd_mm"], "lack_of_fit": lof,
        "fe_runs": predictor.fe_runs, "fe_seconds": predictor.fe_seconds,
    }
    if force is not None:
        overall["force"] = force
    return Comparison(pts, overall, table, notes, curves, phantoms, data_hash(df), predictor.config.to_dict())
