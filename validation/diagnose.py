"""Which physical effect is missing? Fit each candidate from the effects library, score it, rank them.

For each candidate the model is re-run with the effect on over a grid of its parameter, on a coarser
*diagnosis mesh* (FE runs kept in the result store: the grid does not depend on the data, so a second
diagnosis, or one seed after another, costs no FE run), and scored on the measurement points:

- the diagnosis mesh's error is corrected by the baseline's ratio between the user's mesh and it, point by
  point (the effects change the motion by a factor that the mesh barely alters);
- between the grid's values the predictions are interpolated (PCHIP, in the log of a parameter that spans
  decades), so the fitted value is not tied to the grid; the winner is run once more at its fitted value
  and scored on that run (``confirm``);
- the baseline's uncertain parameters (:data:`validation.fitting.NUISANCE`: skin modulus and thickness,
  target depth, the freed part of a partial support) are refitted with every candidate, and with the
  baseline itself, as a penalised linear fit (:mod:`validation.fitting`);
- ``chi2``: ``sum z^2`` at the best value (z with the pooled replicate uncertainty, as in ``compare``), and
  ``objective`` = chi2 + the uncertain parameters' prior penalty;
- ``aicc``: ``objective + 2k + 2k(k+1)/(m-k-1)`` with the noise level from the replicates (``k``: the
  effect's parameter plus the uncertain parameters' effective number; ``m`` points);
- the fitted quantities: the target motion at every point and, where the file gives ``force_n`` with repeats,
  the indentor force (its own pooled replicate uncertainty), stacked into one vector of points in units of
  their uncertainties (:class:`Quantities`): the force is what separates friction and the support from a
  stiffer skin, whose motion signatures are alike;
- ``heldout_rms_z``: leave-one-condition-out (both quantities of the condition left out together): the
  parameter and the uncertain parameters are chosen on the other conditions and the left-out condition
  predicted; the RMS of those errors in units of the uncertainty (``heldout_rmse_mm``: the motion's in mm);
- ``delta_chi2``: the objective's improvement over the baseline; the fitted value is *distinguishable*
  from the baseline when it exceeds F(1, df_pe) at 95 % (chi^2_1's 3.84 with stated uncertainties: the
  pooled variance is itself estimated), and its interval is the profile-likelihood one: the values whose
  objective lies within that of the best, each end interpolated where the profile crosses the level (an end
  that the grid's range does not reach is reported open); the winner's is checked on the reference mesh
  (``_confirm_interval``);
- ``explains``: the groups (as in ``compare``) whose misfit the candidate removes most.

A grid may be on a declared axis (``DiagnosisGrid.axis``: ``ratio`` maps a coefficient ``v`` to ``v / (1 + v)``, so
that an unlimited one is the axis's end) and may hold discrete choices as points (``DiagnosisGrid.choices``: the
bonded contact law stands at an unlimited Coulomb coefficient): an interval that ends at a choice reaches it, and
is not open there.

Candidates are ranked by held-out error (``heldout_rms_z``), those within ``HELDOUT_TIE`` of the best by AICc; the
order in which they are listed plays no part.
*Forward selection*: when the baseline lacks fit and the best candidate is distinguishable and lowers the held-out
error (or keeps it within ``HELDOUT_TIE`` while bringing back an uncertain parameter the baseline pushes beyond
``PUSHED_SDS``: the held-out error does not see the prior penalty), it is selected; the next is sought with it on, up to ``max_effects``. Each remaining candidate is screened
on the product of its single response and the set's (no FE run; a threshold in the set is read where the
candidate moves each point's force, on the points that stay intact); the one whose objective falls most (by
more than a Bonferroni level over the candidates screened) runs as an FE grid with the set on, with the
runner-up where its fall is at least ``RUNNER_UP`` of the best's, and the better of them by held-out error is
added when its fall exceeds that level and its held-out error is lower; the members are then refitted by
coordinate descent (each over its grid within ``REFIT_WIDTH`` places of its value, with the others on, until
none moves; a member's interval the union of its passes') and the set is confirmed on the reference mesh. The selected members'
own parameters are refitted linearly beside the uncertain ones while another is swept. The runs with effects
already on are stored like the single ones (they depend on the data only through the members' values).

Three outcomes: the baseline (its uncertain parameters refitted, their priors counted as observations in the
lack-of-fit test, so that a fit needing implausible values fails it) agrees within the noise:
*no missing effect detectable*, with the smallest systematic error this data could have detected; the selected
set removes the lack of fit: *effect X is missing* (or *effects X and Y*, each with its interval, the held-out
error after each step and the evidence for each step on the objective the ranking uses); it does not: *a
missing effect is present but none of the library explains it*, with what the best set explained and which
group is left. Two candidates whose fitted predictions differ by less than the noise at every measured point
are reported as indistinguishable, with the kinds of measurement that would separate them (the effects'
``revealed_by``). An uncertain parameter that the baseline pushes beyond ``PUSHED_SDS`` prior sds is named in the
message as evidence, with where the selected set keeps it.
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

from fem.effects import registry
from fem.errors import FEError
from fem.params import EffectSpec, ModelConfig, PhantomParams
from validation.compare import (
    ALPHA,
    _groups,
    compare,
    fit_p_value,
    group_table,
    measurement_points,
)
from validation.fitting import (
    NUISANCE,
    Nuisance,
    ProfileInterval,
    fit_nuisance,
    axis_maps,
    interpolated,
    leave_one_out,
    profile_interval,
    quadratic_interval,
)
from validation.predict import Predictor, fe_jobs, predict_points, prefetch

logger = logging.getLogger(__name__)

LR_95 = float(stats.chi2.ppf(0.95, 1))


@dataclass(frozen=True)
class Candidate:
    """One effect and the grid of its fitted parameter (the other parameters at ``fixed``), from the effect's
    own ``diagnosis`` declaration."""

    effect: str
    parameter: str | None
    grid: tuple[Any, ...]
    fixed: dict[str, Any] = field(default_factory=dict)
    threshold: bool = False
    held_at: tuple[Any, ...] = ()
    cost: str = "linear"
    axis: str | None = None
    choices: dict[Any, dict[str, Any]] = field(default_factory=dict)

    def spec(self, value: Any) -> EffectSpec:
        value = self.runnable(value)
        params = dict(self.fixed)
        if value in self.choices:  # a discrete choice (the bonded law) stands at this value of the grid
            params.update(self.choices[value])
        elif self.parameter is not None:
            params[self.parameter] = value
        return EffectSpec(self.effect, params)

    def runnable(self, value: Any) -> Any:
        """``value``, or where it lies between the grid's last value and a choice beyond it (a Coulomb
        coefficient above 2, towards the bonded law), the nearer of the two on the grid's axis: no run of the
        effect stands between them."""
        if not _beyond_values(self, value):
            return value
        last = max(v for v in self.grid if v not in self.choices)
        beyond = min(v for v in self.choices if float(v) > last)
        fwd, _ = axis_maps(self.axis_for(sorted(self.grid)))
        return beyond if abs(float(fwd(float(beyond))) - float(fwd(float(value)))) < abs(float(fwd(float(value))) - float(fwd(float(last)))) else last

    def label(self, value: Any) -> str:
        """``parameter = value`` as a user reads it (a discrete choice by its settings)."""
        if value in self.choices:
            return ", ".join(f"{k} {v}" for k, v in self.choices[value].items())
        if self.parameter is None:
            return self.effect
        run = self.runnable(value)
        return f"{self.parameter} = {value:.4g}" + ("" if run == value else f" (run as {self.label(run)})")

    def axis_for(self, values: Sequence[Any]) -> str:
        """How the fit interpolates between ``values`` (the grid's ``axis``; by default the log where positive
        values span a decade)."""
        if self.axis is not None:
            return self.axis
        ok = self.parameter is not None and len(values) >= 2 and min(values) > 0 and max(values) / min(values) >= 10.0
        return "log" if ok else "linear"


def candidates() -> dict[str, Candidate]:
    """Every effect that declares a diagnosis grid, plug-ins included (``--effects`` picks a subset); the fit
    interpolates between the grid's values."""
    return {name: Candidate(name, g.parameter, g.values, dict(g.fixed), g.threshold, g.held_at, e.cost, g.axis,
                            {k: dict(v) for k, v in g.choices.items()})
            for name, e in sorted(registry().items()) if (g := e.diagnosis) is not None}


DIAGNOSIS_REFINEMENT = 0.5
"""The diagnosis mesh's refinement (``diagnose --mesh-refinement``; the reference is the configuration's own mesh)."""
MESH_ORDER = 1.8
"""The order of convergence taken for the reference mesh's discretisation error (Richardson's estimate from the
diagnosis mesh and the reference, which widens the intervals): the median of the observed orders of the P2 target
motion and force in the convergence studies (``runs/convergence``, three cases, refinements 0.71-2.8: 0.8 to 3.6).
The error is a bias shared by neighbouring points; the intervals count it as independent per point, which the
battery's coverage (15 of 15) and the plug-in's (3 of 3) bear out for the effects tried."""


INTACT_MARGIN = 0.98
"""The selection's screen trusts a point with a threshold in the set while its force stays below this fraction
of the threshold (a point just below it punctures on a slightly finer mesh)."""
RUNNER_UP = 0.5
"""A screened candidate runs as an FE grid beside the best one when its objective falls at least this fraction
of the best's."""
MAX_EFFECTS = 2
"""The default bound on the effects a diagnosis selects (``diagnose --max-effects``): each beyond the first costs
two FE grids with the others on."""
VERIFIED = 2
"""At most this many candidates for the next effect run as FE grids with the selected ones on: the best by the
screen, and the runner-up where ``RUNNER_UP`` holds (whether the data can tell the two apart)."""


@dataclass
class Scored:
    name: str
    parameter: str | None
    best: Any
    interval: tuple[Any, Any] | None
    chi2: float
    objective: float
    aicc: float
    heldout_rmse_mm: float
    """Leave-one-condition-out RMS error of the motion."""
    delta_chi2: float
    distinguishable: bool
    predictions: np.ndarray
    """At the best value, the uncertain parameters refitted."""
    failures: list[str]
    raw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """At the best value, the uncertain parameters at their nominal values (mesh-corrected)."""
    k_eff: float = 0.0
    confirmed: bool = False
    """Scored on an FE run at the fitted value (not the interpolation)."""
    interpolation_error_u: float | None = None
    """The interpolation's largest error at the fitted value, in units of the points' uncertainty."""
    explains: list[str] = field(default_factory=list)
    sensitivities: np.ndarray | None = None
    """The uncertain parameters' relative sensitivities at the best value (points x parameters)."""
    heldout_rms_z: float = float("nan")
    """Leave-one-condition-out RMS error of every fitted quantity in units of its uncertainty (the ranking's)."""
    profile: ProfileInterval | None = None
    """The interval with its open ends (``interval`` is its ``(low, high)``)."""
    evaluated_range: tuple[float, float] | None = None
    """The smallest and largest parameter values that ran."""
    axis: str = "linear"
    """How the grid's parameter is interpolated (:data:`validation.fitting.AXES`)."""
    column: np.ndarray | None = None
    """The predictions' relative change per unit of the parameter on its axis at the best value: its column when
    another effect is fitted with this one on (``None`` for a threshold, whose response is a jump)."""
    column_sd: float = 1.0
    """The prior sd of that column's coefficient: the evaluated range on the axis (it only keeps the fit finite)."""
    label: str = ""
    """The fitted value as a user reads it (``Candidate.label``)."""

    def to_dict(self) -> dict[str, Any]:
        return {"effect": self.name, "parameter": self.parameter, "fitted": json_value(self.best), "fitted_label": self.label,
                "interval": None if self.interval is None else [json_value(v) for v in self.interval],
                "chi2": self.chi2, "objective": self.objective, "aicc": self.aicc, "heldout_rmse_mm": self.heldout_rmse_mm,
                "heldout_rms_z": self.heldout_rms_z, "delta_chi2": self.delta_chi2, "distinguishable_from_baseline": self.distinguishable,
                "interval_open_ends": None if self.profile is None else [self.profile.open_low, self.profile.open_high],
                "confirmed_by_fe_run": self.confirmed, "interpolation_error_u": self.interpolation_error_u,
                "explains": self.explains, "failed_runs": self.failures}


def _predictions(points: pd.DataFrame, phantoms: dict[str, PhantomParams], predictor: Predictor) -> tuple[np.ndarray, np.ndarray]:
    """Motion and indentor force at every point (NaN where a run failed)."""
    pred, _ = predict_points(points, phantoms, predictor)
    failed = pred["model"] == "failed"
    if failed.any():
        raise FEError(f"{pred.loc[failed, 'condition'].iloc[0]}: {pred.loc[failed, 'model_note'].iloc[0]}")
    return pred["predicted_mm"].to_numpy(float), pred["predicted_force_n"].to_numpy(float)


@dataclass(frozen=True)
class Quantities:
    """What a diagnosis fits, stacked into one vector: the motion at every point, then the indentor force at
    the points where the file gives it and the replicates give it an uncertainty (``force``: their indices;
    a point with one repeat takes the pooled replicate sd). Every fit, test and held-out error runs on the
    stack, each entry in units of its own uncertainty, motion and force decorrelated (:meth:`whitening`)."""

    force: np.ndarray

    def stack(self, motion: Any, force: Any) -> np.ndarray:
        return np.concatenate([np.asarray(motion), np.asarray(force)[self.force]])

    def per_point(self, values: Any) -> np.ndarray:
        """A property of the points (a label, a mask, a force) repeated for each of their quantities."""
        return self.stack(values, values)

    def whitening(self, m: int, rho: float) -> np.ndarray | None:
        """The matrix that decorrelates each point's motion and force errors (in units of their
        uncertainties, correlation ``rho`` from the replicates: one indentor position moves both), so that
        the stacked chi^2 counts them as the evidence they are; ``None`` without force."""
        if not self.force.size:
            return None
        s = math.sqrt(1.0 - rho**2)
        W = np.eye(m + self.force.size)
        rows = m + np.arange(self.force.size)
        W[rows, rows] = 1.0 / s
        W[rows, self.force] = -rho / s
        return W

    @property
    def names(self) -> list[str]:
        return ["motion", "force"] if self.force.size else ["motion"]


def _aicc(chi2: float, k: int, m: int) -> float:
    return chi2 + 2 * k + (2 * k * (k + 1) / (m - k - 1) if m - k - 1 > 0 else float("inf"))


def detectable_rms_mm(u: np.ndarray, dof: int, df_pe: int, power: float = 0.8) -> float:
    """The RMS systematic error (over the points ``u`` it acts on, in units of their uncertainties) that the
    lack-of-fit test on ``dof`` degrees of freedom (those points and any others, such as the force) detects
    with probability ``power`` at the 5 % level: the noncentral F's noncentrality solved for."""
    from scipy.optimize import brentq

    if dof <= 0:
        return float("nan")
    if df_pe > 0:
        crit = stats.f.ppf(1 - ALPHA, dof, df_pe)
        miss = lambda lam: stats.ncf.cdf(crit, dof, df_pe, lam) - (1 - power)
    else:
        crit = stats.chi2.ppf(1 - ALPHA, dof)
        miss = lambda lam: stats.ncx2.cdf(crit, dof, lam) - (1 - power)
    hi = 1.0
    while miss(hi) > 0 and hi < 1e4:  # bracket the root from below: the noncentral F's cdf is NaN far out
        hi *= 2.0
    lam = brentq(miss, 1e-9, hi)
    return math.sqrt(lam / u.size) * float(np.sqrt(np.mean(np.square(u))))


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
    groups: pd.DataFrame = field(default_factory=pd.DataFrame)
    """Where the baseline fails: ``compare``'s group table (the nominal parameters)."""
    refitted_groups: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The same with the uncertain parameters refitted: the pattern they do not explain."""
    nuisance: list[str] = field(default_factory=list)
    baseline_nuisance: dict[str, dict[str, float]] = field(default_factory=dict)
    """The uncertain parameters refitted to the baseline: change (relative when ``relative``) and in prior sds."""
    best_nuisance: dict[str, dict[str, float]] = field(default_factory=dict)
    """The same, refitted with the winning effect on."""
    mesh_correction_rms: float = 0.0
    """RMS of (reference / diagnosis mesh - 1) over the points: the size of the mesh correction."""
    diagnosis_refinement: float = 1.0
    baseline_heldout_rms_z: float = float("nan")
    quantities: list[str] = field(default_factory=lambda: ["motion"])
    """The measured quantities fitted: the motion, and the indentor force where the file gives it."""
    selected: list[Scored] = field(default_factory=list)
    """The effects the forward selection chose, in order, each fitted with the others on."""
    steps: list[dict[str, Any]] = field(default_factory=list)
    """The selection's steps: what was screened and verified, what was added, the held-out error after it."""
    max_effects: int = MAX_EFFECTS
    set_objective: float | None = None
    """The selected set's objective on the reference mesh."""

    @property
    def worst_group(self) -> dict[str, Any] | None:
        """The group where the baseline fails most (the first significant one), or ``None``."""
        failing = self.groups[self.groups["significant"]] if not self.groups.empty else self.groups
        return None if failing.empty else failing.iloc[0].to_dict()

    @property
    def selection_heldout_rms_z(self) -> float | None:
        """The held-out error (units of the uncertainty) after the last effect selected (``None``: none selected)."""
        accepted = [r for r in self.steps if r.get("added")]
        return accepted[-1]["heldout_rms_z"] if accepted else None

    def best_config(self) -> ModelConfig:
        """The model configuration with the selected effects on at their fitted values (also when the data
        still lack fit after them: the set that explains most is the user's next model)."""
        if not self.selected:
            raise ValueError(f"no effect to apply: the diagnosis says {self.outcome!r} and selects none ({self.message})")
        return _set_config(self.config, candidates(), [(s.name, s.best) for s in self.selected])

    def to_dict(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "message": self.message, "ranking": [s.to_dict() for s in self.ranking],
                "baseline": {"chi2": self.baseline_chi2, "heldout_rmse_mm": self.baseline_heldout_rmse_mm,
                             "heldout_rms_z": self.baseline_heldout_rms_z}, "quantities": self.quantities,
                "lack_of_fit": self.lack_of_fit, "indistinguishable": self.indistinguishable,
                "detectable_mm": self.detectable_mm, "not_run": self.not_run, "config": self.config.to_dict(),
                "worst_group": self.worst_group, "groups": self.groups.to_dict(orient="records"),
                "groups_refitted": self.refitted_groups.to_dict(orient="records"),
                "uncertain_parameters": {"refitted": self.nuisance, "baseline": self.baseline_nuisance,
                                         "with_best": self.best_nuisance},
                "diagnosis_mesh": {"refinement": self.diagnosis_refinement, "correction_rms": self.mesh_correction_rms},
                "selected": [s.to_dict() for s in self.selected], "selection_steps": self.steps, "max_effects": self.max_effects,
                "set_objective": self.set_objective}

    def summary(self) -> str:
        lines = [self.message, (f"fitted: {' and '.join(self.quantities)}; baseline (uncertain parameters refitted): "
                                f"chi2 {self.baseline_chi2:.1f}, held-out RMSE {self.baseline_heldout_rmse_mm:.4f} mm, "
                                f"{self.baseline_heldout_rms_z:.2f} in units of the uncertainty")]
        worst = self.worst_group
        if worst is not None:
            lines.append(f"where the baseline fails most: {worst['family']} {worst['group']} (bias {worst['bias_mm']:+.4f} mm, "
                         f"p = {worst['p_holm']:.2g})")
        if self.baseline_nuisance:
            lines.append("uncertain parameters refitted: " + ", ".join(
                f"{k} {v['change']:+.1%}" if v["relative"] else f"{k} {v['change']:+.3g}" for k, v in self.baseline_nuisance.items()))
        lines += ["rank  effect                 fitted                 held-out RMSE  (z)      AICc     delta chi2  distinguishable"]
        for i, s in enumerate(self.ranking, 1):
            fit = "-" if s.parameter is None else f"{s.parameter}={s.best:.4g}"
            lines.append(f"{i:>4}  {s.name:<22} {fit:<22} {s.heldout_rmse_mm:10.4f} mm {s.heldout_rms_z:6.2f}  {s.aicc:8.1f} {s.delta_chi2:10.1f}  "
                         f"{'yes' if s.distinguishable else 'no'}" + (f"  explains {s.explains[0]}" if s.explains else ""))
        for i, r in enumerate(self.steps, 1):
            if r.get("added"):
                lines.append(f"step {i}: + {r['added']} -> {', '.join(f'{k} {v}' for k, v in r['values'].items())}; "
                             f"objective {r['objective']:.1f}, held-out {r['heldout_rms_z']:.2f} (z)")
            else:
                lines.append(f"step {i}: nothing added ({r.get('why', '')})")
        for name, why in self.not_run.items():
            lines.append(f"not run: {name} ({why})")
        for pair in self.indistinguishable:
            lines.append(f"cannot tell {pair['effects'][0]} from {pair['effects'][1]} with this data; "
                         f"a measurement of {', '.join(pair['separated_by'])} would")
        return "\n".join(lines)


def diagnose(df: pd.DataFrame, config: ModelConfig | None = None, base: PhantomParams | None = None,
             effects: Sequence[str] | None = None, cache: Any = None, sigma_mm: float | None = None,
             nuisance: Sequence[Nuisance] = NUISANCE, mesh_refinement: float | None = DIAGNOSIS_REFINEMENT,
             confirm: bool = True, workers: int = 2, progress: bool = False, max_effects: int = MAX_EFFECTS) -> Diagnosis:
    """Rank the candidate effects for the measurements ``df`` (see the module docstring).

    ``config`` is the model as the user runs it (its mesh is the reference mesh); the candidates' grids run
    on ``mesh_refinement`` (``None``: the config's own mesh), corrected by the reference/diagnosis ratio of
    the baseline. ``nuisance`` are the baseline's uncertain parameters refitted with every candidate.
    ``confirm`` runs the winner once more at its fitted value on the reference mesh (its scores then use
    that run). The FE runs that do not depend on the data are run up front on ``workers`` processes.
    ``progress`` shows bars over those runs and over the candidates. ``max_effects`` bounds the forward
    selection (1: the best single effect only).
    """
    from sampling.progress import progress_bar

    config = config or ModelConfig()
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: got {workers!r}; allowed: an integer >= 1")
    if isinstance(max_effects, bool) or not isinstance(max_effects, int) or max_effects < 1:
        raise ValueError(f"max_effects: got {max_effects!r}; allowed: an integer >= 1")
    pool = candidates()
    names = sorted(set(effects)) if effects is not None else sorted(pool)  # sorted: listing order is irrelevant
    unknown = [n for n in names if n not in pool]
    if unknown:
        raise ValueError(f"effects: unknown {', '.join(unknown)}; candidates: {', '.join(sorted(pool))}")
    coarse = config if mesh_refinement is None else config.replaced(mesh_refinement=float(mesh_refinement))
    # A candidate that cannot run in this configuration (its conflicts hook says why) is reported, not run.
    conflicting: dict[str, str] = {}
    for name in names:
        try:
            _with_effect(coarse, pool[name], pool[name].grid[0])
        except ValueError as exc:
            conflicting[name] = f"cannot run in this configuration: {str(exc).split(': ', 1)[-1]}"
    names = [n for n in names if n not in conflicting]
    points, phantoms, _ = measurement_points(df, base, sigma_mm)
    m = len(points)
    weighed = points["u_force_n"].notna().to_numpy() if "u_force_n" in points else np.zeros(m, bool)
    qty = Quantities(np.flatnonzero(weighed))
    u = qty.stack(points["u_mm"], points.get("u_force_n", np.zeros(m)))
    y = qty.stack(points["measured_mm"], points.get("measured_force_n", np.zeros(m)))
    M = len(y)
    conditions = qty.per_point(points["condition"])
    W = qty.whitening(m, float(points.attrs.get("motion_force_correlation", 0.0)))
    used = [nu for nu in nuisance if any(nu.applies(p) for p in phantoms.values())]
    prefetch(_planned_runs(points, phantoms, config, coarse, names, used), cache, workers, progress=progress)
    baseline_cmp = compare(df, Predictor(config=config, kind="fe", cache=cache), base, sigma_mm)
    failed = baseline_cmp.points["model"] == "failed"
    if failed.any():
        raise ValueError("diagnose: the baseline model could not run condition(s) "
                         + ", ".join(map(repr, baseline_cmp.points.loc[failed, "condition"].unique()))
                         + "; a diagnosis needs the baseline everywhere (see targetmotion compare)")
    reference_force = baseline_cmp.points["predicted_force_n"].to_numpy(float)
    reference = qty.stack(baseline_cmp.points["predicted_mm"].to_numpy(float), reference_force)

    def run_both(cfg: ModelConfig, phs: dict[str, PhantomParams] = phantoms) -> tuple[np.ndarray, np.ndarray]:
        p, f = _predictions(points, phs, Predictor(config=cfg, kind="fe", cache=cache))
        if not (np.isfinite(p).all() and np.isfinite(f).all()):
            raise FEError("an FE run failed")
        return p, f

    def run(cfg: ModelConfig, phs: dict[str, PhantomParams] = phantoms) -> np.ndarray:
        return qty.stack(*run_both(cfg, phs))

    # The diagnosis mesh's error, from the baseline on both meshes: every candidate is scaled by it, and a
    # parameter that is a force is read through the meshes' force ratio (where a threshold is reached).
    ratio, force_ratio = np.ones(M), np.ones(m)
    if coarse != config:
        coarse_motion, coarse_force = run_both(coarse)
        coarse_pred = qty.stack(coarse_motion, coarse_force)
        ratio = np.where(np.abs(coarse_pred) > 0, reference / coarse_pred, 1.0)
        force_ratio = np.where(np.abs(coarse_force) > 0, reference_force / coarse_force, 1.0)
    base_coarse = reference / ratio
    # The reference mesh's own discretisation error, for the intervals: Richardson's estimate from the two meshes.
    u_model = None
    if coarse != config and coarse.mesh_refinement != config.mesh_refinement:
        r = config.mesh_refinement / coarse.mesh_refinement
        rr = max(r, 1.0 / r) ** MESH_ORDER  # the finer mesh's error is |difference| / (rr - 1), the coarser's rr times it
        u_model = np.sqrt(u**2 + (np.abs(reference - base_coarse) / (rr - 1.0) * (1.0 if r > 1 else rr)) ** 2)
    # The uncertain parameters' relative sensitivities (one prior sd, at the baseline, diagnosis mesh).

    def sensitivities(cfg: ModelConfig, at: np.ndarray) -> np.ndarray:
        cols = []
        for nu in used:
            cols.append((run(cfg, _shifted(phantoms, nu)) / np.where(at > 0, at, 1.0) - 1.0) / nu.prior_sd)
        return np.column_stack(cols) if cols else np.zeros((M, 0))

    J = sensitivities(coarse, base_coarse)
    prior = np.array([nu.prior_sd for nu in used])
    df_pe = int(points.attrs["df_pe"])
    pooled = df_pe > 0 and bool((points["n"] >= 2).all())
    lr_crit = float(stats.f.ppf(0.95, 1, df_pe)) if df_pe > 0 else LR_95  # the pooled variance is estimated
    base_fit = fit_nuisance(reference, y, u, J, prior, W=W)
    base_obj = base_fit.chi2 + base_fit.penalty
    _, base_held = leave_one_out(reference, y, u, J, prior, conditions, W)
    base_loco, base_loco_z = _heldout(base_held, y, u, m, W)
    # The priors of the uncertain parameters count as observations (one each, one parameter each): the
    # lack of fit is the objective (data + prior penalty) on m degrees of freedom; a baseline that fits the
    # data only with implausible parameters lacks fit.
    base_dof = M
    base_p = fit_p_value(base_obj, base_dof, df_pe, pooled)
    lof = {"tested": True, "chi2": base_fit.chi2, "penalty": base_fit.penalty, "dof": base_dof, "p_value": base_p,
           "significant": bool(base_p < ALPHA), "compare": baseline_cmp.overall["lack_of_fit"]}
    fitted_pts = _with_predictions(points, base_fit.predictions[:m])
    refitted_groups = group_table(fitted_pts, df_pe)
    group_masks = {(f, lab): qty.per_point(msk.to_numpy()) for f, lab, msk in _groups(fitted_pts)}

    not_run: dict[str, str] = dict(conflicting)
    ranking: list[Scored] = []
    evaluations: dict[str, dict[Any, np.ndarray]] = {}
    forces: dict[str, dict[Any, np.ndarray]] = {}  # every point's force (the reference's scale), for the selection's screen
    held_sensitivities: dict[str, dict[Any, np.ndarray]] = {}
    bar = progress_bar(len(names), enabled=progress, desc="diagnose", unit="effect")
    for name in names:
        bar.update()
        bar.set_postfix(effect=name)
        cand = pool[name]
        evaluated: dict[Any, np.ndarray] = {}
        failures: list[str] = []
        for value in cand.grid:
            try:
                motion, force = run_both(_with_effect(coarse, cand, value))
                evaluated[value] = qty.stack(motion, force) * ratio
                forces.setdefault(name, {})[value] = force * force_ratio
            except (FEError, ValueError) as exc:
                failures.append(f"{cand.effect if cand.parameter is None else f'{cand.parameter}={value}'}: {exc}")
        if not evaluated:
            logger.warning("diagnose: every run of %s failed: %s", name, "; ".join(failures))
            not_run[name] = "; ".join(failures)
            continue
        evaluations[name] = evaluated
        threshold, J_held = None, None
        if cand.threshold:
            # Past the threshold the motion responds to the uncertain parameters as the punctured phantom does,
            # and differently early and late: sensitivities at several punctured states (``held_at``). The
            # lowest alone (everything punctured in the first steps) made a 6 mm point, punctured late, 60 %
            # too sensitive to the skin's thickness.
            threshold = qty.per_point(reference_force)
            J_held = {}
            for at in (v for v in cand.held_at if v in evaluated):
                try:
                    J_held[at] = sensitivities(_with_effect(coarse, cand, at), evaluated[at] / ratio)
                except (FEError, ValueError) as exc:
                    failures.append(f"sensitivities at {cand.parameter}={at:g}: {exc}")
            if not J_held:
                failures.append("no punctured sensitivities; the baseline's used")
                J_held = {min(evaluated): J}
            held_sensitivities[name] = J_held
        ranking.append(_score(name, cand, evaluated, y, u, J, prior, conditions, base_obj, lr_crit, m, failures,
                              qty.per_point(force_ratio) if _unit(name, cand.parameter) == "N" else None,
                              threshold, J_held, W, u_model))
        logger.info("diagnose: %s best %s = %s, objective %.1f (baseline %.1f)", name, cand.parameter,
                    ranking[-1].best, ranking[-1].objective, base_obj)
    bar.close()
    ranking = _ranked(ranking)
    if confirm and ranking and ranking[0].parameter is not None and not any(
            math.isclose(ranking[0].best, v, rel_tol=1e-9) for v in evaluations[ranking[0].name]) and not _beyond_values(
            pool[ranking[0].name], ranking[0].best):
        top = ranking[0]
        cand = candidates()[top.name]
        try:
            p = run(_with_effect(config, cand, top.best))  # on the reference mesh: no correction needed
            top.interpolation_error_u = float(np.max(np.abs(p - top.raw) / u))
            fit = fit_nuisance(p, y, u, top.sensitivities, prior, W=W)
            k = 1 + fit.k_eff
            top.chi2, top.objective, top.aicc, top.predictions, top.raw = fit.chi2, fit.chi2 + fit.penalty, \
                _aicc(fit.chi2 + fit.penalty, k, M), fit.predictions, p
            top.delta_chi2 = base_obj - top.objective
            top.distinguishable = top.delta_chi2 > lr_crit
            top.k_eff = k
            top.confirmed = True
        except (FEError, ValueError) as exc:
            top.failures.append(f"confirmation at {cand.parameter}={top.best:g}: {exc}")
        ranking = _ranked(ranking)
    if confirm and ranking and ranking[0].profile is not None and not candidates()[ranking[0].name].threshold:
        _confirm_interval(ranking[0], candidates()[ranking[0].name], lambda v: run(_with_effect(config, candidates()[ranking[0].name], v)),
                          y, u if u_model is None else u_model, prior, lr_crit, W)
    for s in ranking:
        s.explains = _explains(s, base_fit.predictions, y, u, group_masks)
    detectable = detectable_rms_mm(u[:m], M, df_pe)
    significant = lof["significant"]
    top = ranking[0] if ranking else None
    fitted_params = _shifts(used, base_fit.theta)
    # Forward selection: the best single effect, when it is distinguishable and lowers the held-out error,
    # then the next one with it on, until none passes or ``max_effects`` are selected.
    chosen: SetFit | None = None
    steps: list[dict[str, Any]] = []
    pairs: list[dict[str, Any]] = []
    brought_back = top is not None and _brings_back(fitted_params, _shifts(used, fit_nuisance(top.raw, y, u, top.sensitivities,
                                                                                             prior, W=W).theta))
    if significant and top is not None and top.distinguishable and (
            top.heldout_rms_z < base_loco_z or (brought_back and top.heldout_rms_z <= (1.0 + HELDOUT_TIE) * base_loco_z)):
        chosen = SetFit([top], top.raw, top.predictions, top.chi2, top.objective, top.heldout_rms_z, top.heldout_rmse_mm,
                        top.sensitivities if top.sensitivities is not None else J)
        steps.append({"set_before": [], "added": top.name, "objective": top.objective, "heldout_rms_z": top.heldout_rms_z,
                      "heldout_rmse_mm": top.heldout_rmse_mm, "values": {top.name: top.label}, "level": lr_crit,
                      "evidence": evidence_label(base_obj, top.objective, lr_crit)})
        ctx = _Context(y, u, u_model, J, prior, conditions, W, m, lr_crit, df_pe, qty, reference, ratio, force_ratio, coarse,
                       config, pool, evaluations, forces, reference_force, held_sensitivities, run_both,
                       lambda cfgs: prefetch([j for c in cfgs for j in fe_jobs(points, phantoms, c)], cache, workers))

        def step_crit(n: int) -> float:  # the next effect's level: Bonferroni over the candidates screened
            return float(stats.f.ppf(1 - ALPHA / n, 1, df_pe)) if df_pe > 0 else float(stats.chi2.ppf(1 - ALPHA / n, 1))

        while len(chosen.members) < max_effects:
            found, record, close = _select_next(ctx, chosen, names, step_crit)
            steps.append(record)
            pairs += close
            if found is None:
                break
            chosen = found
    best_set = chosen.members if chosen is not None else ([top] if top is not None else [])
    best_nuisance = {} if not best_set else _shifts(used, fit_nuisance(
        chosen.raw if chosen is not None else top.raw, y, u, chosen.J_nu if chosen is not None else top.sensitivities,
        prior, W=W).theta)
    fmt = {s.name: _formatter(pool[s.name]) for s in best_set}
    if not significant:
        outcome, message = "none_detectable", (
            f"no missing effect detectable: the model agrees with the measurements within the noise; a systematic "
            f"error of {detectable:.4f} mm (RMS over the points) would have been detected with 80 % probability")
    elif chosen is not None and not _still_lacks_fit(chosen.objective, M - sum(s.parameter is not None for s in chosen.members),
                                                     df_pe, pooled):
        if len(chosen.members) == 1:
            fit = "" if top.parameter is None else f" with {top.label}" + (
                f" (interval {top.profile.describe(fmt[top.name])})" if top.profile else "")
            outcome, message = "missing", (f"effect {top.name} is missing{fit}: held-out error {base_loco:.4f} -> "
                                           f"{top.heldout_rmse_mm:.4f} mm" + (
                                               f" ({' and '.join(qty.names)} in units of their uncertainty: {base_loco_z:.2f} -> "
                                               f"{top.heldout_rms_z:.2f})" if qty.force.size else ""))
            message += "; " + evidence(base_obj, top.objective, lr_crit) + _pushed(fitted_params, best_nuisance, top.name)
        else:
            outcome, message = "missing", _set_message(chosen, steps, fmt, base_obj, base_loco, base_loco_z, lr_crit, qty) + \
                _pushed(fitted_params, best_nuisance, " and ".join(chosen.names))
    else:
        left = None
        if chosen is not None:
            left = _left(chosen.predictions, y, u, group_masks)
            explained = _explains(Scored(chosen.names[0], None, None, None, chosen.chi2, chosen.objective, 0, 0, 0, False,
                                         chosen.predictions, []), base_fit.predictions, y, u, group_masks)
            what = (f"the best set ({' and '.join(f'{s.name} with {s.label}' if s.parameter else s.name for s in chosen.members)})"
                    f", which explains {explained[0] if explained else 'no group'} (the objective falls {base_obj:.1f} -> "
                    f"{chosen.objective:.1f}; held-out error {base_loco_z:.2f} -> {chosen.heldout_rms_z:.2f} in units of the "
                    f"uncertainty; one that explained the data would leave about {M})")
        elif top is not None:
            left = _left(top.predictions, y, u, group_masks)
            what = (f"the best candidate ({top.name}), which explains {top.explains[0] if top.explains else 'no group'} "
                    f"(the objective falls {base_obj:.1f} -> {top.objective:.1f}; one that explained the data would leave about {M})")
        else:
            what = "the best candidate (none ran)"
        outcome, message = "not_in_library", (
            "a missing effect is present but none of the library explains it: the residuals stay significant after "
            + what + (f"; what is left: {left}" if left else "")
            + _pushed(fitted_params, best_nuisance, None if not best_set else " and ".join(s.name for s in best_set)))
    if outcome != "missing":
        pairs = []  # the selection's close calls matter only where it names effects
    if top is not None and outcome == "missing":
        for other in ranking[1:]:
            close = np.all(np.abs(other.predictions - top.predictions) < 2.0 * u) and other.objective - top.objective < LR_95
            if close and not any(set(p["effects"]) == {top.name, other.name} for p in pairs):
                pairs.append({"effects": [top.name, other.name], "separated_by": _separating(top.name, other.name)})
    return Diagnosis(outcome, message, ranking, base_fit.chi2, base_loco, lof, pairs, detectable, config, not_run,
                     groups=baseline_cmp.groups, refitted_groups=refitted_groups, nuisance=[nu.label() for nu in used], baseline_nuisance=fitted_params,
                     best_nuisance=best_nuisance, mesh_correction_rms=float(np.sqrt(np.mean((ratio[:m] - 1) ** 2))),
                     diagnosis_refinement=coarse.mesh_refinement, baseline_heldout_rms_z=base_loco_z, quantities=qty.names,
                     selected=[] if chosen is None else chosen.members, steps=steps, max_effects=max_effects,
                     set_objective=None if chosen is None else chosen.objective)


def _formatter(cand: Candidate) -> Any:
    """How a value of ``cand``'s parameter reads in a message (a discrete choice by its name)."""
    return lambda v: cand.label(v).split(" = ", 1)[-1] if v not in cand.choices else cand.label(v)


def _set_message(chosen: SetFit, steps: list[dict[str, Any]], fmt: dict[str, Any], base_obj: float, base_loco: float,
                 base_loco_z: float, lr_crit: float, qty: Quantities) -> str:
    """The message for two or more effects: each with its value and interval, the held-out error after each
    step, and the evidence for each on the objective the ranking uses."""
    parts = []
    for s in chosen.members:
        parts.append(s.name if s.parameter is None else f"{s.name} with {s.label}" + (
            f" (interval {s.profile.describe(fmt[s.name])})" if s.profile else ""))
    accepted = [r for r in steps if r.get("added")]
    trail = " -> ".join([f"{base_loco_z:.2f}"] + [f"{r['heldout_rms_z']:.2f} (+{r['added']})" for r in accepted])
    objectives = [base_obj] + [r["objective"] for r in accepted]
    ev = [f"for {r['added']}: " + evidence(before, r["objective"], r["level"]).replace("evidence ", "", 1)
          for before, r in zip(objectives, accepted)]
    return (f"effects {' and '.join(chosen.names)} are missing: {'; '.join(parts)}; held-out error in units of the "
            f"uncertainty ({' and '.join(qty.names)}) {trail}, motion {base_loco:.4f} -> {chosen.heldout_rmse_mm:.4f} mm; "
            f"evidence {'; '.join(ev)}")


@dataclass
class _Context:
    """What every fit of one diagnosis shares (the data, the meshes' correction, the runs already made)."""

    y: np.ndarray
    u: np.ndarray
    u_model: np.ndarray | None
    J: np.ndarray
    prior: np.ndarray
    conditions: np.ndarray
    W: np.ndarray | None
    m: int
    lr_crit: float
    df_pe: int
    qty: Quantities
    reference: np.ndarray
    ratio: np.ndarray
    force_ratio: np.ndarray
    coarse: ModelConfig
    config: ModelConfig
    pool: dict[str, Candidate]
    evaluations: dict[str, dict[Any, np.ndarray]]
    forces: dict[str, dict[Any, np.ndarray]]
    """Every point's force in each candidate's single runs (the reference's scale)."""
    reference_force: np.ndarray
    held: dict[str, dict[Any, np.ndarray]]
    run_both: Any
    """``(config) -> (motion, force)`` at every point (``FEError`` where a run fails)."""
    prefetch: Any
    """``(configs) -> None``: run them up front on the diagnosis's processes."""

    def run(self, cfg: ModelConfig) -> np.ndarray:
        return self.qty.stack(*self.run_both(cfg))


@dataclass
class SetFit:
    """Selected effects fitted together: each member's value and interval with the others on."""

    members: list[Scored]
    raw: np.ndarray
    """The predictions at the members' values, the uncertain parameters nominal (the reference mesh's scale)."""
    predictions: np.ndarray
    chi2: float
    objective: float
    heldout_rms_z: float
    heldout_rmse_mm: float
    J_nu: np.ndarray
    """The uncertain parameters' sensitivities there."""

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.members]


def _set_config(cfg: ModelConfig, pool: dict[str, Candidate], members: Sequence[tuple[str, Any]]) -> ModelConfig:
    for name, value in members:
        cfg = _with_effect(cfg, pool[name], value)
    return cfg


def _columns(members: Sequence[Scored], M: int) -> tuple[np.ndarray, np.ndarray]:
    """The members' own parameters as linear columns (relative change per unit of each on its axis), refitted
    with the uncertain parameters when another effect is swept; a threshold has none."""
    cols = [(s.column, s.column_sd) for s in members if s.column is not None]
    if not cols:
        return np.zeros((M, 0)), np.zeros(0)
    return np.column_stack([c for c, _ in cols]), np.array([sd for _, sd in cols])


def _nuisance_J(ctx: _Context, members: Sequence[Scored]) -> np.ndarray:
    """The uncertain parameters' sensitivities with ``members`` on: a threshold's punctured ones, else the baseline's."""
    q = ctx.prior.size
    for s in members:
        if ctx.pool[s.name].threshold and s.sensitivities is not None:
            return s.sensitivities[:, :q]
    return ctx.J


def _fit_in_set(ctx: _Context, name: str, evaluated: dict[Any, np.ndarray], others: Sequence[Scored], base_obj: float,
                threshold_force: np.ndarray | None, failures: list[str], keep: np.ndarray | None = None,
                base_raw: np.ndarray | None = None) -> Scored:
    """``name`` fitted over ``evaluated`` (predictions with ``others`` on) as ``_score`` does, the others'
    parameters refitted linearly beside the uncertain ones. ``keep`` (a mask of the stacked points) fits on
    those points alone, its objective's fall measured from ``base_raw`` (the set's predictions) on them."""
    cand = ctx.pool[name]
    M, q = len(ctx.y), ctx.prior.size
    cols, sds = _columns(others, M)
    J_nu = _nuisance_J(ctx, others)
    J = np.hstack([J_nu, cols])
    prior = np.concatenate([ctx.prior, sds])
    threshold = J_held = None
    if cand.threshold:
        threshold = ctx.qty.per_point(threshold_force)
        J_held = {at: np.hstack([Jh, cols]) for at, Jh in ctx.held.get(name, {}).items()} or {min(evaluated): J}
    scale = ctx.qty.per_point(ctx.force_ratio) if _unit(name, cand.parameter) == "N" else None
    y, u, conditions, W, u_model, m = ctx.y, ctx.u, ctx.conditions, ctx.W, ctx.u_model, ctx.m
    if keep is not None:
        y, u, conditions, J, m = y[keep], u[keep], conditions[keep], J[keep], int(keep[:ctx.m].sum())
        W = None if W is None else W[np.ix_(keep, keep)]
        u_model = None if u_model is None else u_model[keep]
        evaluated = {v: p[keep] for v, p in evaluated.items()}
        threshold = None if threshold is None else threshold[keep]
        scale = None if scale is None else scale[keep]
        J_held = None if J_held is None else {at: Jh[keep] for at, Jh in J_held.items()}
        fit = fit_nuisance(base_raw[keep], y, u, J_nu[keep], ctx.prior, W=W)
        base_obj = fit.chi2 + fit.penalty
    s = _score(name, cand, evaluated, y, u, J, prior, conditions, base_obj, ctx.lr_crit, m, failures,
               scale, threshold, J_held, W, u_model)
    s.sensitivities = s.sensitivities[:, :q]
    return s


def _swept(ctx: _Context, name: str, values: Sequence[Any], others: Sequence[Scored], base_obj: float) -> Scored | None:
    """FE runs of ``name`` over ``values`` with ``others`` on at their values (diagnosis mesh, stored), fitted."""
    cand = ctx.pool[name]
    fixed = [(s.name, s.best) for s in others]
    configs = {v: _set_config(ctx.coarse, ctx.pool, [*fixed, (name, v)]) for v in values}
    without = _set_config(ctx.coarse, ctx.pool, fixed)
    ctx.prefetch(list(configs.values()) + ([without] if cand.threshold else []))
    evaluated, failures = {}, []
    for v, cfg in configs.items():
        try:
            evaluated[v] = ctx.run(cfg) * ctx.ratio
        except (FEError, ValueError) as exc:
            failures.append(f"{cand.label(v)} with {', '.join(s.name for s in others)}: {exc}")
    if not evaluated:
        logger.warning("diagnose: every run of %s with %s failed: %s", name, fixed, "; ".join(failures))
        return None
    force = None
    if cand.threshold:  # the force a point reaches with the others on, which the threshold is read against
        try:
            force = ctx.run_both(without)[1] * ctx.force_ratio
        except (FEError, ValueError) as exc:
            failures.append(f"the force with {', '.join(s.name for s in others)}: {exc}")
            return None
    return _fit_in_set(ctx, name, evaluated, others, base_obj, force, failures)


REFIT_WIDTH = 1
"""A member is refitted with the others on over the grid's values within this many places of its value (the
whole grid when its interval reaches the window's end)."""
REFIT_PASSES = 4
"""Passes of the coordinate descent over the set's members (the earlier ones, the new one, and so on while they move)."""
SAME_VALUE = 0.005
"""A refitted value within this fraction of its grid's span (on the grid's axis) has not moved."""


def _around(cand: Candidate, value: Any, width: int = 2) -> list[Any]:
    """The grid's values within ``width`` places of the one nearest ``value`` on the grid's axis."""
    order = sorted(cand.grid)
    fwd, _ = axis_maps(cand.axis_for(order))
    t = np.asarray(fwd(np.asarray(order, float)), float)
    j = int(np.argmin(np.abs(t - float(fwd(float(value))))))
    return order[max(j - width, 0):j + width + 1]


def _screened(ctx: _Context, cur: SetFit, name: str) -> tuple[dict[Any, np.ndarray], np.ndarray | None]:
    """``name``'s predictions with the set on, without an FE run: its single response (relative to the
    baseline) times the set's; with the points the screen trusts (``None``: all). A threshold in the set (a
    rupture) is read where the candidate moves each point's force: a point punctures where its force with the
    candidate on reaches the threshold, so a stiffer skin or a raised friction punctures earlier, which the
    product alone would miss. A punctured point's motion responds to the candidate unlike the intact one's (a
    raised friction lowers it by 60 % where it lowers the intact motion by a third), so the screen keeps the
    points that stay intact at every value of the candidate's grid."""
    rel = {v: p / np.where(np.abs(ctx.reference) > 0, ctx.reference, 1.0) for v, p in ctx.evaluations[name].items()}
    thr = next((s for s in cur.members if ctx.pool[s.name].threshold and s.name in ctx.evaluations), None)
    if thr is None or ctx.pool[name].threshold or name not in ctx.forces or thr.best is None:
        return {v: cur.raw * r for v, r in rel.items()}, None
    grid = ctx.evaluations[thr.name]
    values = sorted(grid)
    P = np.array([grid[v] for v in values])
    axis = ctx.pool[thr.name].axis_for(values)
    at = float(np.clip(thr.best, values[0], values[-1]))
    f0 = np.where(np.abs(ctx.reference_force) > 0, ctx.reference_force, 1.0)

    def read(change: np.ndarray) -> np.ndarray:
        # The threshold's grid read where the forces are ``change`` x the baseline's: at ``at / change`` (a point
        # reaching the threshold at ``change`` x its force), the jump kept at the force it ran with (``interpolated``
        # divides both the value read and the point's force by ``scale``).
        _, dense = interpolated(values, P, axis, n=2, scale=ctx.qty.per_point(ctx.force_ratio * change),
                                threshold=ctx.qty.per_point(ctx.reference_force * change), span=(at, at))
        return dense[0]

    others = 1.0
    if len(cur.members) > 1:  # the rest of the set, relative (the threshold alone is read from its grid)
        alone = read(np.ones_like(f0))
        others = cur.raw / np.where(np.abs(alone) > 0, alone, 1.0)
    approx = {v: others * read(ctx.forces[name][v] / f0) * rel[v] for v in rel if v in ctx.forces[name]}
    highest = np.max([ctx.reference_force] + [ctx.forces[name][v] for v in approx], axis=0)
    intact = highest < INTACT_MARGIN * float(thr.best)
    return approx, (ctx.qty.per_point(intact) if intact.sum() >= 2 else None)


def _select_next(ctx: _Context, cur: SetFit, names: Sequence[str], step_crit: Any) -> tuple[SetFit | None, dict[str, Any], list[dict[str, Any]]]:
    """One step of the forward selection: every remaining candidate screened on its predictions with the set on
    (``_screened``, no FE run), the ``VERIFIED`` whose objective falls most run as FE grids with the set on, the
    best of those that pass added, and every member before it refitted with it on (its grid around its value);
    the set confirmed on the reference mesh. Returns the new set (``None`` when nothing passes), the step's
    record, and the pairs of verified candidates the data cannot tell apart."""
    screened: list[Scored] = []
    set_force: np.ndarray | None = None  # the force with the set on, which a threshold is read against
    for name in names:
        if name in cur.names or name not in ctx.evaluations:
            continue
        cand = ctx.pool[name]
        try:
            _set_config(ctx.coarse, ctx.pool, [*((s.name, s.best) for s in cur.members), (name, cand.grid[0])])
        except ValueError:
            continue  # it cannot run with the set (its conflicts hook)
        approx, keep = _screened(ctx, cur, name)
        if cand.threshold and set_force is None:
            try:
                set_force = ctx.run_both(_set_config(ctx.coarse, ctx.pool, [(s.name, s.best) for s in cur.members]))[1] * ctx.force_ratio
            except (FEError, ValueError) as exc:
                logger.warning("diagnose: the force with %s failed (%s); %s not screened", cur.names, exc, name)
                continue
        screened.append(_fit_in_set(ctx, name, approx, cur.members, cur.objective, set_force if cand.threshold else None, [],
                                    keep, cur.raw))
    crit = step_crit(max(len(screened), 1))
    # Ranked by the objective's fall, the likelihood ratio the approximation estimates, at the step's level (one
    # below it would not be added); the held-out error is judged on the FE grids (the approximation's own is
    # noisier than the differences between candidates).
    passing = sorted((s for s in screened if s.delta_chi2 > crit), key=lambda s: -s.delta_chi2)
    record: dict[str, Any] = {"set_before": cur.names, "screened": {s.name: {"delta_objective": s.delta_chi2, "heldout_rms_z": s.heldout_rms_z}
                                                                 for s in screened},
                              "verified": {}, "added": None, "level": crit}
    if not passing:
        record["why"] = f"no candidate passes the screen (the objective's fall with the set on above {crit:.2f})"
        return None, record, []
    verified: list[Scored] = []
    # The runner-up is run too where the screen cannot set it apart (its fall at least half the best's): the
    # data may not tell the two apart, and the approximation may have ranked them wrong.
    for s in [p for p in passing[:VERIFIED] if p.delta_chi2 >= RUNNER_UP * passing[0].delta_chi2]:
        v = _swept(ctx, s.name, ctx.pool[s.name].grid, cur.members, cur.objective)
        if v is not None:
            verified.append(v)
            record["verified"][v.name] = {"fitted": json_value(v.best), "delta_objective": v.delta_chi2, "heldout_rms_z": v.heldout_rms_z}
    verified = _ranked(verified)
    new = next((v for v in verified if v.delta_chi2 > crit and v.heldout_rms_z < cur.heldout_rms_z), None)
    if new is None:
        best = verified[0] if verified else None
        record["why"] = ("every verification run failed" if best is None else
                         f"{best.name} with the set on: the objective falls {cur.objective:.1f} -> {best.objective:.1f} "
                         f"(needs more than {crit:.2f}) and the held-out error {cur.heldout_rms_z:.2f} -> {best.heldout_rms_z:.2f}")
        return None, record, []
    pairs = []
    for other in (v for v in verified if v is not new):
        if other.delta_chi2 > crit and np.all(np.abs(other.predictions - new.predictions) < 2.0 * ctx.u) and other.objective - new.objective < LR_95:
            pairs.append({"effects": [new.name, other.name], "separated_by": _separating(new.name, other.name)})
    members, last = [*cur.members, new], new
    # Coordinate descent: the earlier members refitted with the new one on, then whichever did not move refitted
    # against those that did, until none moves (a threshold trades off with another effect, and has no linear
    # column to be refitted by while the other is swept: one pass left a rupture 2 % low beside a friction 25 % low).
    pending = list(range(len(cur.members)))
    # Each pass's interval holds the others at their values; the joint region is wider along the trade-off, and
    # the descent's path traces it: a member's interval is the union of its passes' (the new one's from its grid on).
    seen: dict[str, ProfileInterval] = {} if new.profile is None else {new.name: new.profile}
    for _ in range(REFIT_PASSES):
        moved = []
        for i in pending:
            if members[i].parameter is None:
                continue
            again = _refit(ctx, members[i], [s for j, s in enumerate(members) if j != i], cur.objective)
            if again is None:
                continue
            # Taken whatever its objective: the fit it replaces counted this member's own change through its
            # linear column, which the set's runs at the members' values do not make.
            if not _same_value(ctx.pool[again.name], again.best, members[i].best):
                moved.append(i)
            if again.profile is not None:
                seen[again.name] = again.profile = again.profile.union(seen[again.name]) if again.name in seen else again.profile
                again.interval = (again.profile.low, again.profile.high)
            members[i] = last = again
        if not moved:
            break
        pending = [j for j in range(len(members)) if j not in moved]
    cfg = _set_config(ctx.config, ctx.pool, [(s.name, s.best) for s in members])
    J_nu = _nuisance_J(ctx, members)
    try:
        raw = ctx.run(cfg)  # on the reference mesh: no correction
        fit = fit_nuisance(raw, ctx.y, ctx.u, J_nu, ctx.prior, W=ctx.W)
    except (FEError, ValueError) as exc:
        next(s for s in members if s.name == new.name).failures.append(f"the set on the reference mesh: {exc}; the diagnosis mesh's kept")
        raw, fit = last.raw, fit_nuisance(last.raw, ctx.y, ctx.u, J_nu, ctx.prior, W=ctx.W)
    out = SetFit(members, raw, fit.predictions, fit.chi2, fit.chi2 + fit.penalty, last.heldout_rms_z, last.heldout_rmse_mm, J_nu)
    figures = dict(objective=out.objective, heldout_rms_z=out.heldout_rms_z, heldout_rmse_mm=out.heldout_rmse_mm,
                   evidence=evidence_label(cur.objective, out.objective, crit), values={s.name: s.label for s in members})
    if not out.objective < cur.objective - crit:  # the confirmation on the reference mesh must keep the fall
        record.update(rejected={"effect": new.name, **figures},
                      why=f"{new.name}'s fall does not hold on the reference mesh ({cur.objective:.1f} -> {out.objective:.1f})")
        return None, record, []
    record.update(added=new.name, **figures)
    return out, record, pairs


def _refit(ctx: _Context, member: Scored, others: Sequence[Scored], base_obj: float) -> Scored | None:
    """``member`` swept over its grid within ``REFIT_WIDTH`` places of its value with ``others`` on, and over the
    whole grid when its interval reaches the window's end rather than the grid's."""
    cand = ctx.pool[member.name]
    again = _swept(ctx, member.name, _around(cand, member.best, REFIT_WIDTH), others, base_obj)
    grid = cand.grid
    if again is not None and again.profile is not None and (
            (again.profile.open_low and again.profile.low > min(grid)) or (again.profile.open_high and again.profile.high < max(grid))):
        again = _swept(ctx, member.name, grid, others, base_obj)
    return again


def _same_value(cand: Candidate, a: Any, b: Any) -> bool:
    """Whether two fitted values differ by less than ``SAME_VALUE`` of the grid's span on its axis."""
    fwd, _ = axis_maps(cand.axis_for(sorted(cand.grid)))
    t = np.asarray(fwd(np.asarray([a, b, min(cand.grid), max(cand.grid)], float)), float)
    return bool(abs(t[0] - t[1]) <= SAME_VALUE * abs(t[3] - t[2]))


def _separating(a: str, b: str) -> list[str]:
    """The kinds of measurement that would tell ``a`` from ``b`` (what reveals one and not the other, else either)."""
    ra, rb = set(registry()[a].revealed_by), set(registry()[b].revealed_by)
    return sorted(ra ^ rb) or sorted(ra | rb)


def _confirm_interval(top: Scored, cand: Candidate, run_at: Any, y: np.ndarray, u: np.ndarray, prior: np.ndarray,
                      lr_crit: float, W: np.ndarray | None) -> None:  # u: with the model's error (``u_model``)
    """The winner's interval checked on the reference mesh: FE runs at its closed ends and at the best value,
    the profile objective there (the uncertain parameters refitted), and the parabola through the three; the
    interval becomes the union of the diagnosis mesh's and the parabola's, so that neither the diagnosis mesh's
    correction nor the parabola's shape alone decides where it ends."""
    prof = top.profile
    ends = [v for v, open_ in ((prof.low, prof.open_low), (prof.high, prof.open_high)) if not open_]
    if len(ends) < 2 or not prof.low < top.best < prof.high or not all(math.isfinite(float(v)) for v in ends) or any(
            _beyond_values(cand, v) for v in (prof.low, top.best, prof.high)):
        return  # a choice at an end (the bonded law), or a value short of it that runs as it, is no parabola's point
    try:
        objective = []
        for value in (prof.low, top.best, prof.high):
            p = top.raw if value == top.best and top.confirmed else run_at(value)  # the confirmation's run, once
            fit = fit_nuisance(p, y, u, top.sensitivities, prior, W=W)
            objective.append(fit.chi2 + fit.penalty)
    except (FEError, ValueError) as exc:
        top.failures.append(f"interval on the reference mesh: {exc}")
        return
    found = quadratic_interval((prof.low, top.best, prof.high), tuple(objective), lr_crit, top.axis)
    if found is None:
        top.failures.append("interval on the reference mesh: the profile there is not convex (or not finite); the diagnosis mesh's kept")
        return
    first, last = top.evaluated_range  # the values that ran: the parabola is not taken beyond them
    lo, hi = max(found[0], first), min(found[1], last)
    top.profile = prof.union(ProfileInterval(lo, hi, prof.open_low or (lo <= first and lo not in cand.choices),
                                             prof.open_high or (hi >= last and hi not in cand.choices)))
    top.interval = (top.profile.low, top.profile.high)


def _shifted(phantoms: dict[str, PhantomParams], nu: Nuisance) -> dict[str, PhantomParams]:
    return {pid: nu.shifted(p, 1.0) if nu.applies(p) else p for pid, p in phantoms.items()}


def _planned_runs(points: pd.DataFrame, phantoms: dict[str, PhantomParams], config: ModelConfig, coarse: ModelConfig,
                  names: Sequence[str], used: Sequence[Nuisance]) -> list[tuple[PhantomParams, ModelConfig]]:
    """Every FE run a diagnosis makes whatever the data: the baseline on both meshes, the sensitivities,
    every candidate's grid (the slowest first, so that two processes finish together)."""
    jobs = fe_jobs(points, phantoms, config) + fe_jobs(points, phantoms, coarse)
    for nu in used:
        jobs += fe_jobs(points, _shifted(phantoms, nu), coarse)
    pool = candidates()
    for name in names:
        cand = pool[name]
        for value in cand.grid:
            jobs += fe_jobs(points, phantoms, _with_effect(coarse, cand, value))
        for at in cand.held_at:
            for nu in used:
                jobs += fe_jobs(points, _shifted(phantoms, nu), _with_effect(coarse, cand, at))
    slow = {name for name, c in pool.items() if c.cost != "linear"}  # runs that cost several linear ones
    return sorted(jobs, key=lambda j: (not j[1].effects or j[1].effects[-1].name not in slow, j[0].geometry != "hemisphere"))


def _unit(effect: str, parameter: str | None) -> str:
    return next((p.unit for p in registry()[effect].parameters if p.name == parameter), "")


def _with_effect(cfg: ModelConfig, cand: Candidate, value: Any) -> ModelConfig:
    return cfg.replaced(effects=(*[e for e in cfg.effects if e.name != cand.effect], cand.spec(value)))


def _with_predictions(points: pd.DataFrame, pred: np.ndarray) -> pd.DataFrame:
    out = points.copy()
    out["predicted_mm"] = pred
    out["error_mm"] = pred - out["measured_mm"]
    out["z"] = out["error_mm"] / out["u_mm"]
    return out


def _shifts(used: Sequence[Nuisance], theta: np.ndarray) -> dict[str, dict[str, float]]:
    """Every uncertain parameter's fitted shift (``_nuisance_value``), by its field."""
    return {nu.field: _nuisance_value(nu, th) for nu, th in zip(used, theta)}


def _nuisance_value(nu: Nuisance, theta: float) -> dict[str, float]:
    """A fitted shift as the parameter's change (relative for a log-scaled one) and in prior sds."""
    change = math.expm1(theta) if nu.log else theta
    return {"change": float(change), "relative": bool(nu.log), "prior_sds": float(theta / nu.prior_sd)}


def _rank_key(s: Scored) -> tuple[float, float, str]:
    return (round(s.heldout_rms_z, 12), s.aicc, s.name)


HELDOUT_TIE = 0.05
"""Held-out errors within this fraction of the best one are a tie, broken by AICc: where every candidate predicts
the held-out conditions within the noise (the baseline's uncertain parameters absorbing the effect), the
held-out error cannot rank them and the likelihood can."""


def _ranked(scored: Sequence[Scored]) -> list[Scored]:
    """By held-out error (``_rank_key``), the candidates tied with the best (``HELDOUT_TIE``) first by AICc."""
    order = sorted(scored, key=_rank_key)
    if not order:
        return order
    tied = [s for s in order if s.heldout_rms_z <= (1.0 + HELDOUT_TIE) * order[0].heldout_rms_z]
    return sorted(tied, key=lambda s: (s.aicc, s.name)) + [s for s in order if s not in tied]


def _heldout(held: np.ndarray, y: np.ndarray, u: np.ndarray, m: int, W: np.ndarray | None = None) -> tuple[float, float]:
    """Held-out predictions' RMS error of the motion (the first ``m`` entries, mm) and of the whole stack in
    units of the uncertainties (decorrelated by ``W``)."""
    z = (held - y) / u
    return float(np.sqrt(np.mean((held[:m] - y[:m]) ** 2))), float(np.sqrt(np.mean(np.square(z if W is None else W @ z))))


def _score(name: str, cand: Candidate, evaluated: dict[Any, np.ndarray], y: np.ndarray, u: np.ndarray,
           J: np.ndarray, prior: np.ndarray, conditions: np.ndarray, base_obj: float, lr_crit: float, m: int,
           failures: list[str], scale: np.ndarray | None = None, threshold: np.ndarray | None = None,
           J_held: dict[Any, np.ndarray] | None = None, W: np.ndarray | None = None,
           u_model: np.ndarray | None = None) -> Scored:
    """One candidate's fit: its parameter over the interpolated grid, the uncertain parameters refitted at
    every value; held-out error with both chosen without the left-out condition. ``u_model``: the points'
    uncertainty with the model's own error in it, for the interval (its profile joins the one in ``u``)."""
    values = sorted(evaluated)
    P = np.array([evaluated[v] for v in values])

    def fitted(vals: np.ndarray, preds: np.ndarray) -> tuple[list[np.ndarray], list[Any]]:
        Jvs = [J if threshold is None else _punctured_sensitivities(float(v), threshold, J, J_held, scale) for v in vals]
        return Jvs, [fit_nuisance(p, y, u, Jv, prior, W=W) for p, Jv in zip(preds, Jvs)]

    log = cand.axis_for(values)  # the axis of the interpolation and the interval
    if cand.parameter is not None and len(values) >= 2:
        dense_values, dense = interpolated(values, P, log, scale=scale, threshold=threshold)
        Js, fits = fitted(dense_values, dense)
        # Finer between the best value's neighbours: the data can pin a parameter closer than the grid's
        # step (a threshold whose held force is measured to a few mN).
        j = int(np.argmin([f.chi2 + f.penalty for f in fits]))
        fine_values, fine = interpolated(values, P, log, n=41, scale=scale, threshold=threshold,
                                         span=(dense_values[max(j - 1, 0)], dense_values[min(j + 1, dense_values.size - 1)]))
        new = ~np.isclose(fine_values[:, None], dense_values[None, :], rtol=1e-9, atol=0.0).any(axis=1)
        fine_J, fine_fits = fitted(fine_values[new], fine[new])
        order = np.argsort(np.concatenate([dense_values, fine_values[new]]), kind="stable")
        dense_values = np.concatenate([dense_values, fine_values[new]])[order]
        P = np.concatenate([dense, fine[new]])[order]
        Js, fits = [(Js + fine_J)[o] for o in order], [(fits + fine_fits)[o] for o in order]
    else:
        dense_values = np.asarray(values, dtype=object)
        Js, fits = fitted(dense_values, P)
    objective = np.array([f.chi2 + f.penalty for f in fits])
    i = int(np.argmin(objective))
    labels = list(dict.fromkeys(conditions))
    held = np.empty(len(y))
    loo = [leave_one_out(p, y, u, Jv, prior, conditions, W) for p, Jv in zip(P, Js)]
    obj_out = np.array([o for o, _ in loo])  # (values, conditions)
    for c, label in enumerate(labels):
        rows = conditions == label
        held[rows] = loo[int(np.argmin(obj_out[:, c]))][1][rows]
    k_par = 0 if cand.parameter is None else 1
    k = k_par + fits[i].k_eff
    held_mm, held_z = _heldout(held, y, u, m, W)
    best = dense_values[i] if cand.parameter is None else float(dense_values[i])
    profile = None
    if k_par and len(values) >= 2:
        profile = profile_interval(dense_values.astype(float), objective, lr_crit, log)
        if u_model is not None:
            wide = [fit_nuisance(p, y, u_model, Jv, prior, W=W) for p, Jv in zip(P, Js)]
            profile = profile.union(profile_interval(dense_values.astype(float), np.array([f.chi2 + f.penalty for f in wide]),
                                                     lr_crit, log))
    if profile is not None:  # an end at a discrete choice (the bonded law) is that choice, not the grid running out
        profile = ProfileInterval(profile.low, profile.high, profile.open_low and profile.low not in cand.choices,
                                  profile.open_high and profile.high not in cand.choices)
    interval = None if profile is None else (profile.low, profile.high)
    delta = base_obj - float(objective[i])
    column, column_sd = None, 1.0
    if k_par and len(values) >= 2 and threshold is None:
        fwd, _ = axis_maps(log)
        t = np.asarray(fwd(dense_values.astype(float)), float)
        lo, hi = max(i - 1, 0), min(i + 1, len(t) - 1)
        column = (P[hi] - P[lo]) / (t[hi] - t[lo]) / np.where(np.abs(P[i]) > 0, P[i], 1.0)
        column_sd = float(t[-1] - t[0])
    return Scored(name, cand.parameter, best, interval, fits[i].chi2, float(objective[i]), _aicc(float(objective[i]), k, len(y)),
                  held_mm, delta, k_par > 0 and delta > lr_crit, fits[i].predictions,
                  failures, raw=P[i], k_eff=k, sensitivities=Js[i], heldout_rms_z=held_z, profile=profile, axis=log,
                  evaluated_range=(float(min(values)), float(max(values))) if k_par else None,
                  column=column, column_sd=column_sd, label=cand.label(best))


def json_value(v: Any) -> Any:
    """A fitted value for JSON: an unlimited one (the bonded law's coefficient) as ``"inf"`` (``"-inf"``)."""
    return ("inf" if v > 0 else "-inf") if isinstance(v, float) and math.isinf(v) else v


def _punctured_sensitivities(value: float, threshold: np.ndarray, J: np.ndarray, held: dict[Any, np.ndarray],
                             scale: np.ndarray | None = None) -> np.ndarray:
    """The sensitivities at threshold ``value``: a point whose force it does not reach keeps the baseline's
    ``J``; one it punctures takes those run at the ``held`` value nearest ``value`` (in its log) among the
    ones that puncture that point too (below its force on the diagnosis mesh, ``threshold / scale``), else
    the lowest."""
    out = J.copy()
    at = np.array(sorted(held), dtype=float)
    on_run = threshold if scale is None else threshold / scale
    for i in np.flatnonzero(value < threshold):
        ok = at[at < on_run[i]]
        nearest = ok[np.argmin(np.abs(np.log(ok) - math.log(value)))] if ok.size else at[0]
        out[i] = held[nearest][i]
    return out


EVIDENCE = ((6.0, "weak"), (10.0, "strong"), (math.inf, "very strong"))
"""Labels of the objective's fall (twice the log likelihood ratio, prior penalty included) from the baseline to a
candidate, by Kass & Raftery's scale (1995, doi:10.1080/01621459.1995.10476572): up to 6 weak, 6-10 strong,
above very strong; below the likelihood-ratio test's level the candidate is not distinguishable at all."""
PUSHED_SDS = 3.0
"""A baseline that moves an uncertain parameter beyond this many prior sds to fit is evidence in itself."""


def evidence_label(base_objective: float, objective: float, crit: float) -> str:
    """The strength of evidence's label (``EVIDENCE``; ``none`` within the test's level ``crit``)."""
    drop = base_objective - objective
    return "none" if drop <= crit else next(name for limit, name in EVIDENCE if drop <= limit)


def evidence(base_objective: float, objective: float, crit: float) -> str:
    """The strength of evidence for a candidate, on the objective the ranking uses (``EVIDENCE``)."""
    label = evidence_label(base_objective, objective, crit)
    if label == "none":
        return f"evidence none: the objective falls {base_objective:.1f} -> {objective:.1f}, within the test's level {crit:.2f}"
    return f"evidence {label}: the objective (prior penalty included) falls {base_objective:.1f} -> {objective:.1f}"


def _beyond_values(cand: Candidate, value: Any) -> bool:
    """Whether ``value`` lies between the grid's last value and a choice beyond it (a Coulomb coefficient above
    2, towards the bonded law): no run stands there, so the fit is not confirmed by one."""
    plain = [v for v in cand.grid if v not in cand.choices]
    return bool(cand.choices) and bool(plain) and value not in cand.choices and float(value) > max(plain)


def _brings_back(baseline: dict[str, dict[str, float]], with_effect: dict[str, dict[str, float]]) -> bool:
    """Whether the baseline pushes an uncertain parameter beyond ``PUSHED_SDS`` prior sds and the effect keeps
    every such one within them. The held-out error does not see it (each held-out fit pushes the parameter
    as well) and the prior penalty does: where it holds, a held-out error no better than the baseline's
    (within ``HELDOUT_TIE``) does not veto the effect."""
    pushed = [f for f, v in baseline.items() if abs(v["prior_sds"]) > PUSHED_SDS]
    return bool(pushed) and all(f in with_effect and abs(with_effect[f]["prior_sds"]) <= PUSHED_SDS for f in pushed)


def _pushed(baseline: dict[str, dict[str, float]], with_effect: dict[str, dict[str, float]], name: str | None) -> str:
    """The uncertain parameters the baseline pushes beyond ``PUSHED_SDS`` prior sds, and where the effect keeps them."""
    parts = []
    for field_name, v in baseline.items():
        if abs(v["prior_sds"]) > PUSHED_SDS:
            after = with_effect.get(field_name)
            back = "" if after is None or name is None else f", {name} {'keep' if ' and ' in name else 'keeps'} it at {after['prior_sds']:+.1f}"
            parts.append(f"{field_name} {v['prior_sds']:+.1f} prior sds{back}")
    return "" if not parts else "; to fit without it the baseline moves " + "; ".join(parts)


def _left(predictions: np.ndarray, y: np.ndarray, u: np.ndarray, masks: dict[tuple[str, str], np.ndarray]) -> str | None:
    """The group whose misfit the fitted ``predictions`` leave largest (its chi^2 per point)."""
    after = ((predictions - y) / u) ** 2
    worst = max(((float(after[mk].mean()), f"{f} {lab}") for (f, lab), mk in masks.items() if mk.any()), default=None)
    return None if worst is None else f"{worst[1]} (chi2 per point {worst[0]:.1f})"


def _explains(s: Scored, base_pred: np.ndarray, y: np.ndarray, u: np.ndarray,
              masks: dict[tuple[str, str], np.ndarray]) -> list[str]:
    """The groups whose misfit the candidate removes most (their chi^2 drop, largest first, top three)."""
    before = ((base_pred - y) / u) ** 2
    after = ((s.predictions - y) / u) ** 2
    drops = sorted(((float(before[mk].sum() - after[mk].sum()), f"{f} {lab}") for (f, lab), mk in masks.items()),
                   reverse=True)
    return [f"{label} (chi2 -{d:.0f})" for d, label in drops[:3] if d > 0]


def _still_lacks_fit(chi2: float, dof: float, df_pe: int, pooled: bool = True) -> bool:
    """The lack-of-fit test on the candidate's residuals (``compare``'s test, ``dof`` = points - fitted)."""
    return dof > 0 and fit_p_value(chi2, dof, df_pe, pooled) < ALPHA
