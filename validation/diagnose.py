"""Which physical effect is missing? Fit each candidate from the effects library, score it, rank them.

For each candidate the baseline model is re-run with the effect on over a grid of its parameter (FE runs
kept in the result store, so a second diagnosis, or one seed after another, costs nothing) and scored on
the measurement points:

- ``chi2``: ``sum z^2`` at the best grid value (z with the pooled replicate uncertainty, as in ``compare``);
- ``aicc``: ``chi2 + 2k + 2k(k+1)/(m-k-1)`` with the noise level from the replicates (``k`` fitted
  parameters: 1, or 0 for an effect without parameters; ``m`` points);
- ``heldout_rmse_mm``: leave-one-condition-out: the parameter is chosen on the other conditions and the
  left-out condition predicted; the RMS of those errors;
- ``delta_chi2``: the improvement over the baseline; the fitted value is *distinguishable* from the
  baseline when it exceeds F(1, df_pe) at 95 % (chi^2_1's 3.84 with stated uncertainties: the pooled
  variance is itself estimated), and its interval is the evaluated values within that of the best.

Candidates are ranked by held-out error, then AICc; the order in which they are listed plays no part.
Three outcomes: the baseline agrees within the noise (no lack of fit): *no missing effect detectable*,
with the smallest systematic error this data could have detected; the best candidate removes the lack of
fit and lowers the held-out error: *effect X is missing*; it does not: *a missing effect is present but none of the library explains it*.
Two candidates whose fitted predictions differ by less than the noise at every measured point are
reported as indistinguishable, with the kinds of measurement that would separate them (the effects'
``revealed_by``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from fem.errors import FEError
from fem.params import EffectSpec, ModelConfig, PhantomParams
from validation.compare import ALPHA, compare, fit_p_value, measurement_points
from validation.predict import Predictor, predict_points

logger = logging.getLogger(__name__)

LR_95 = float(stats.chi2.ppf(0.95, 1))


@dataclass(frozen=True)
class Candidate:
    """One effect and the grid of its fitted parameter (the other parameters at ``fixed``)."""

    effect: str
    parameter: str | None
    grid: tuple[Any, ...]
    fixed: dict[str, Any] = field(default_factory=dict)

    def spec(self, value: Any) -> EffectSpec:
        params = dict(self.fixed)
        if self.parameter is not None:
            params[self.parameter] = value
        return EffectSpec(self.effect, params)


CANDIDATES: dict[str, Candidate] = {
    "rupture": Candidate("rupture", "threshold_n", (0.05, 0.1, 0.2, 0.35, 0.6, 1.0), {"residual_fraction": 0.5}),
    "support_condition": Candidate("support_condition", "stiffness", (1e-5, 1e-4, 1e-3, 1e-2), {"mode": "foundation"}),
    "contact_friction": Candidate("contact_friction", "coefficient", (0.0, 0.3, 0.6, 1.0), {"law": "coulomb"}),
    "near_incompressible": Candidate("near_incompressible", "poisson_ratio", (0.4, 0.45, 0.49, 0.499), {"scope": "gel"}),
    "interface_slip": Candidate("interface_slip", "shear_stiffness", (1e-6, 1e-5, 1e-4, 1e-3)),
    "viscoelastic": Candidate("viscoelastic", "g1", (0.2, 0.4, 0.6, 0.8), {"tau1_s": 1.0}),
    "gravity": Candidate("gravity", "density_kg_m3", (500.0, 1000.0, 2000.0)),
    "large_deformation": Candidate("large_deformation", None, (None,)),
}
"""The grid each effect is fitted over (``--effects`` picks a subset); a bounded 1-D minimisation between
the best value's neighbours follows (``REFINE_EVALUATIONS``)."""


@dataclass
class Scored:
    name: str
    parameter: str | None
    best: Any
    interval: tuple[Any, Any] | None
    chi2: float
    aicc: float
    heldout_rmse_mm: float
    delta_chi2: float
    distinguishable: bool
    predictions: np.ndarray
    failures: list[str]

    def to_dict(self) -> dict[str, Any]:
        return {"effect": self.name, "parameter": self.parameter, "fitted": self.best, "interval": self.interval,
                "chi2": self.chi2, "aicc": self.aicc, "heldout_rmse_mm": self.heldout_rmse_mm,
                "delta_chi2": self.delta_chi2, "distinguishable_from_baseline": self.distinguishable,
                "failed_runs": self.failures}


def _predictions(points: pd.DataFrame, phantoms: dict[str, PhantomParams], predictor: Predictor) -> np.ndarray:
    pred, _ = predict_points(points, phantoms, predictor)
    return pred["predicted_mm"].to_numpy(float)


def _aicc(chi2: float, k: int, m: int) -> float:
    return chi2 + 2 * k + (2 * k * (k + 1) / (m - k - 1) if m - k - 1 > 0 else float("inf"))


def _loco(z_by_value: np.ndarray, err_by_value: np.ndarray, condition: np.ndarray) -> float:
    """Leave-one-condition-out RMS error: each condition's points (all its times) predicted at the value
    that fits the other conditions best."""
    total = (z_by_value ** 2).sum(axis=1)
    errs = []
    for c in dict.fromkeys(condition):
        cols = condition == c
        others = total - (z_by_value[:, cols] ** 2).sum(axis=1)
        errs.extend(err_by_value[int(np.argmin(others)), cols])
    return float(np.sqrt(np.mean(np.square(errs))))


def detectable_rms_mm(u: np.ndarray, dof: int, df_pe: int, power: float = 0.8) -> float:
    """The RMS systematic error (over the points, in units of their uncertainties ``u``) that the lack-of-fit
    test detects with probability ``power`` at the 5 % level: the noncentral F's noncentrality solved for."""
    from scipy.optimize import brentq

    if dof <= 0:
        return float("nan")
    if df_pe > 0:
        crit = stats.f.ppf(1 - ALPHA, dof, df_pe)
        miss = lambda lam: stats.ncf.cdf(crit, dof, df_pe, lam) - (1 - power)  # noqa: E731
    else:
        crit = stats.chi2.ppf(1 - ALPHA, dof)
        miss = lambda lam: stats.ncx2.cdf(crit, dof, lam) - (1 - power)  # noqa: E731
    lam = brentq(miss, 1e-9, 1e4)
    return math.sqrt(lam / dof) * float(np.sqrt(np.mean(np.square(u))))


@dataclass
class Diagnosis:
    outcome: str
    """``missing``, ``none_detectable`` or ``not_in_library``."""
    message: str
    ranking: list[Scored]
    baseline_chi2: float
    baseline_heldout_rmse_mm: float
    lack_of_fit: dict[str, Any]
    indistinguishable: list[dict[str, Any]]
    detectable_mm: float
    config: ModelConfig
    not_run: dict[str, str] = field(default_factory=dict)
    """Candidates none of whose runs succeeded, with the reasons."""

    def best_config(self) -> ModelConfig:
        """The model configuration with the winning effect on at its fitted value."""
        if self.outcome != "missing":
            raise ValueError(f"no effect to apply: the diagnosis says {self.outcome!r} ({self.message})")
        top = self.ranking[0]
        cand = CANDIDATES[top.name]
        others = [e for e in self.config.effects if e.name != top.name]
        return self.config.replaced(effects=(*others, cand.spec(top.best)))

    def to_dict(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "message": self.message, "ranking": [s.to_dict() for s in self.ranking],
                "baseline": {"chi2": self.baseline_chi2, "heldout_rmse_mm": self.baseline_heldout_rmse_mm},
                "lack_of_fit": self.lack_of_fit, "indistinguishable": self.indistinguishable,
                "detectable_mm": self.detectable_mm, "not_run": self.not_run, "config": self.config.to_dict()}

    def summary(self) -> str:
        lines = [self.message, f"baseline: chi2 {self.baseline_chi2:.1f}, held-out RMSE {self.baseline_heldout_rmse_mm:.4f} mm",
                 "rank  effect                 fitted                 held-out RMSE   AICc     delta chi2  distinguishable"]
        for i, s in enumerate(self.ranking, 1):
            fit = "-" if s.parameter is None else f"{s.parameter}={s.best:g}"
            lines.append(f"{i:>4}  {s.name:<22} {fit:<22} {s.heldout_rmse_mm:10.4f} mm  {s.aicc:8.1f} {s.delta_chi2:10.1f}  "
                         f"{'yes' if s.distinguishable else 'no'}")
        for name, why in self.not_run.items():
            lines.append(f"not run: {name} ({why})")
        for pair in self.indistinguishable:
            lines.append(f"cannot tell {pair['effects'][0]} from {pair['effects'][1]} with this data; "
                         f"a measurement of {', '.join(pair['separated_by'])} would")
        return "\n".join(lines)


def diagnose(df: pd.DataFrame, config: ModelConfig | None = None, base: PhantomParams | None = None,
             effects: Sequence[str] | None = None, cache: Any = None, sigma_mm: float | None = None) -> Diagnosis:
    """Rank the candidate effects for the measurements ``df`` (see the module docstring)."""
    from fem.effects import REGISTRY

    config = config or ModelConfig()
    names = sorted(set(effects)) if effects is not None else sorted(CANDIDATES)  # sorted: listing order is irrelevant
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        raise ValueError(f"effects: unknown {', '.join(unknown)}; candidates: {', '.join(sorted(CANDIDATES))}")
    points, phantoms, _ = measurement_points(df, base, sigma_mm)
    u = points["u_mm"].to_numpy(float)
    measured = points["measured_mm"].to_numpy(float)
    m = len(points)
    baseline_cmp = compare(df, Predictor(config=config, kind="fe", cache=cache), base, sigma_mm)
    failed = baseline_cmp.points["model"] == "failed"
    if failed.any():
        raise ValueError("diagnose: the baseline model could not run condition(s) "
                         + ", ".join(map(repr, baseline_cmp.points.loc[failed, "condition"].unique()))
                         + "; a diagnosis needs the baseline everywhere (see targetmotion compare)")
    base_pred = baseline_cmp.points["predicted_mm"].to_numpy(float)
    conditions = points["condition"].to_numpy()
    df_pe = int(points.attrs["df_pe"])
    lr_crit = float(stats.f.ppf(0.95, 1, df_pe)) if df_pe > 0 else LR_95  # the pooled variance is estimated
    not_run: dict[str, str] = {}
    base_z = (base_pred - measured) / u
    baseline_chi2 = float((base_z ** 2).sum())
    lof = baseline_cmp.overall["lack_of_fit"]
    def evaluate(name: str, value: Any) -> np.ndarray:
        cand = CANDIDATES[name]
        cfg = config.replaced(effects=(*[e for e in config.effects if e.name != name], cand.spec(value)))
        p = _predictions(points, phantoms, Predictor(config=cfg, kind="fe", cache=cache))
        if np.isnan(p).any():
            raise FEError("an FE run failed")
        return p

    ranking: list[Scored] = []
    for name in names:
        cand = CANDIDATES[name]
        evaluated: dict[Any, np.ndarray] = {}
        failures: list[str] = []
        for value in cand.grid:
            try:
                evaluated[value] = evaluate(name, value)
            except (FEError, ValueError) as exc:
                failures.append(f"{cand.parameter}={value}: {exc}")
        if not evaluated:
            logger.warning("diagnose: every run of %s failed: %s", name, "; ".join(failures))
            not_run[name] = "; ".join(failures)
            continue
        if cand.parameter is not None and len(evaluated) >= 2:
            _refine(name, cand, evaluated, measured, u, evaluate, failures)
        values = sorted(evaluated)
        P = np.array([evaluated[v] for v in values])
        Z = (P - measured) / u
        chi2 = (Z ** 2).sum(axis=1)
        i = int(np.argmin(chi2))
        k = 0 if cand.parameter is None else 1
        within = [v for v, c in zip(values, chi2) if c - chi2[i] <= lr_crit]
        interval = (min(within), max(within)) if k else None
        ranking.append(Scored(name, cand.parameter, values[i], interval, float(chi2[i]), _aicc(float(chi2[i]), k, m),
                              _loco(Z, P - measured, conditions) if k else float(np.sqrt(np.mean((P[0] - measured) ** 2))),
                              baseline_chi2 - float(chi2[i]), k > 0 and baseline_chi2 - float(chi2[i]) > lr_crit, P[i], failures))
        logger.info("diagnose: %s best %s = %s, chi2 %.1f (baseline %.1f)", name, cand.parameter, values[i], chi2[i], baseline_chi2)
    ranking.sort(key=lambda s: (round(s.heldout_rmse_mm, 12), s.aicc, s.name))
    base_loco = float(np.sqrt(np.mean((base_pred - measured) ** 2)))
    # The systematic error the lack-of-fit test would have caught with 80 % power.
    detectable = detectable_rms_mm(u, m, df_pe)
    significant = bool(lof.get("significant", baseline_chi2 > stats.chi2.ppf(1 - ALPHA, m)))
    top = ranking[0] if ranking else None
    if not significant:
        outcome, message = "none_detectable", (
            f"no missing effect detectable: the model agrees with the measurements within the noise; a systematic "
            f"error of {detectable:.4f} mm (RMS over the points) would have been detected with 80 % probability")
    elif (top is not None and top.distinguishable and top.heldout_rmse_mm < base_loco
          and not _still_lacks_fit(top.chi2, m - (0 if top.parameter is None else 1), df_pe)):
        fit = "" if top.parameter is None else f" with {top.parameter} = {top.best:g}" + (
            f" (interval {top.interval[0]:g}-{top.interval[1]:g})" if top.interval else "")
        outcome, message = "missing", f"effect {top.name} is missing{fit}: held-out error {base_loco:.4f} -> {top.heldout_rmse_mm:.4f} mm"
    else:
        outcome, message = "not_in_library", (
            "a missing effect is present but none of the library explains it: the residuals stay significant after "
            f"the best candidate ({top.name if top else 'none ran'})")
    pairs = []
    if top is not None:
        for other in ranking[1:]:
            close = np.all(np.abs(other.predictions - top.predictions) < 2.0 * u) and abs(other.chi2 - top.chi2) < LR_95
            if close and outcome == "missing":
                revealed = sorted(set(REGISTRY[top.name].revealed_by) ^ set(REGISTRY[other.name].revealed_by)) or \
                    sorted(set(REGISTRY[top.name].revealed_by) | set(REGISTRY[other.name].revealed_by))
                pairs.append({"effects": [top.name, other.name], "separated_by": revealed})
    return Diagnosis(outcome, message, ranking, baseline_chi2, base_loco, lof, pairs, detectable, config, not_run)


REFINE_EVALUATIONS = 8


def _refine(name: str, cand: Candidate, evaluated: dict[Any, np.ndarray], measured: np.ndarray, u: np.ndarray,
            evaluate: Any, failures: list[str]) -> None:
    """A bounded 1-D minimisation of chi^2 between the best grid value's neighbours (log scale for a grid
    that spans decades), adding every evaluated value to ``evaluated``: the truth is rarely on the grid."""
    from scipy.optimize import minimize_scalar

    values = sorted(evaluated)
    chi2 = [float((((evaluated[v] - measured) / u) ** 2).sum()) for v in values]
    i = int(np.argmin(chi2))
    lo, hi = values[max(i - 1, 0)], values[min(i + 1, len(values) - 1)]
    log = min(values) > 0 and max(values) / min(values) >= 10.0
    fwd, back = (math.log, math.exp) if log else (float, float)

    def objective(x: float) -> float:
        v = float(back(x))
        try:
            evaluated[v] = evaluate(name, v)
        except (FEError, ValueError) as exc:
            failures.append(f"{cand.parameter}={v:g}: {exc}")
            return float("inf")
        return float((((evaluated[v] - measured) / u) ** 2).sum())

    if lo != hi:
        minimize_scalar(objective, bounds=(fwd(lo), fwd(hi)), method="bounded",
                        options={"maxiter": REFINE_EVALUATIONS, "xatol": 1e-3 * abs(fwd(hi) - fwd(lo))})


def _still_lacks_fit(chi2: float, dof: int, df_pe: int) -> bool:
    """The lack-of-fit test on the candidate's residuals (``compare``'s test, ``dof`` = points - fitted)."""
    return dof > 0 and fit_p_value(chi2, dof, df_pe) < ALPHA
