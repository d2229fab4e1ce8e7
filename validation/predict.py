"""The model's predictions for measured conditions: FE runs (cached in a result store), or the surrogate.

Each distinct phantom is run once to the deepest indentation any of its conditions reached (at least the
configuration's ``indentation_mm``) and read at every measured depth by interpolation along the load
steps; the runs are kept in a :class:`sampling.store.ResultStore` keyed by the hash of their inputs, so a
second comparison, or a diagnosis, reuses them. The surrogate answers where it covers a condition: no
physical effect in the configuration, the baseline friction and mesh, the case trained and the
parameters inside its training ranges; ``auto`` uses it there and the FE elsewhere, and every
prediction says which answered.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from fem.effects.rupture import Rupture
from fem.errors import FEError
from fem.params import ModelConfig, PhantomParams

logger = logging.getLogger(__name__)

MODEL_KINDS = ("auto", "fe", "surrogate")
def default_cache() -> Path:
    """The store of FE runs reused across comparisons: ``cache/fe`` in the state home."""
    from fem.paths import home_path

    return home_path("cache", "fe")
MOTION_COLUMNS = ("target_motion_mm", "target_motion_3d_mm", "target_u_mm", "target_v_mm", "target_w_mm")


@dataclass
class Curve:
    """The model's motion against indentation for one phantom: step 0 (nothing) and every load step."""

    indentation_mm: np.ndarray
    columns: dict[str, np.ndarray]
    source: str
    """``fe`` or ``surrogate``."""

    def at(self, depth_mm: np.ndarray, column: str = "target_motion_mm") -> np.ndarray:
        if np.any(np.asarray(depth_mm) > self.indentation_mm[-1] + 1e-9):
            raise ValueError(f"indentation {np.max(depth_mm):g} mm is past the model's last step ({self.indentation_mm[-1]:g} mm)")
        return np.interp(depth_mm, self.indentation_mm, self.columns[column])


def puncture_knot(depth: np.ndarray, cols: dict[str, np.ndarray], threshold_n: float,
                  residual_fraction: float = math.nan) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A curve with the skin's puncture as a knot. The load steps are a few tenths of a millimetre apart and
    at the puncture the force and the motion jump; read along a straight line between the steps on either
    side, the jump would be smeared over a whole step. Up to the threshold the response is linear in the
    indentation (extrapolated from the two steps before the drop to where the force reaches the
    threshold) and from the puncture on the force is held (the first punctured step's state), so the knot's
    two sides are exact for the linear model. Without a force drop, the curve is returned unchanged.

    ``threshold_n`` not finite (the skin punctured at a strain threshold, at a force not known beforehand): the
    force at puncture is the held force over ``residual_fraction``, where that is positive; else the knot is put
    at the last step before the drop."""
    force = cols["force_n"]
    drops = np.flatnonzero(np.diff(force) < 0)
    if drops.size == 0 or drops[0] < 1:
        return depth, cols
    k = int(drops[0])  # last step before the puncture: k, first after: k + 1
    if not math.isfinite(threshold_n):
        threshold_n = force[k + 1] / residual_fraction if residual_fraction > 0 else force[k]
    slope = (force[k] - force[k - 1]) / (depth[k] - depth[k - 1])
    at = depth[k] + (threshold_n - force[k]) / slope if slope > 0 else depth[k]
    at = float(np.clip(at, depth[k], depth[k + 1] - 1e-9))
    new_depth = np.concatenate([depth[:k + 1], [at, at + 1e-9], depth[k + 1:]])
    out = {}
    for c, v in cols.items():
        pre = v[k] + (v[k] - v[k - 1]) / (depth[k] - depth[k - 1]) * (at - depth[k])
        out[c] = np.concatenate([v[:k + 1], [pre, v[k + 1]], v[k + 1:]])
    return new_depth, out


@dataclass
class Predictor:
    """Predicts target motion for phantoms at depths with the FE model or the surrogate."""

    config: ModelConfig = field(default_factory=ModelConfig)
    kind: str = "auto"
    cache: Path | None = field(default_factory=default_cache)
    surrogate_ref: str = "champion"
    _surrogate: object | None = None
    _fe_curves: dict[str, Curve] = field(default_factory=dict)
    fe_runs: int = 0
    fe_seconds: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"model: got {self.kind!r}; allowed: {', '.join(MODEL_KINDS)}")

    # --- surrogate ------------------------------------------------------------------------------------
    def surrogate(self):
        if self._surrogate is None:
            from surrogate.registry import load

            self._surrogate = load(self.surrogate_ref)
        return self._surrogate

    def surrogate_covers(self, params: PhantomParams, depths: np.ndarray) -> tuple[bool, str]:
        """Whether the surrogate may answer for ``params`` at ``depths``, and if not, why."""
        baseline = ModelConfig()
        if self.config.effects:
            return False, "the configuration has physical effects the surrogate was not trained with"
        for f in ("friction", "mesh_refinement", "element_order", "load_steps"):
            if getattr(self.config, f) != getattr(baseline, f):
                return False, f"the configuration's {f} differs from the surrogate's training data"
        model = self.surrogate()
        case = f"{params.geometry}_{params.support}"
        trained = model.meta.get("cases_trained") or {}
        if trained and not trained.get(case, False):
            return False, f"the surrogate was not trained on the {params.geometry} with {params.support} support"
        pushed = np.asarray(depths, dtype=float)
        pushed = pushed[pushed > 0]  # at no indentation nothing moves: nothing to ask the surrogate
        if pushed.size == 0:
            return True, ""
        try:
            p = model.predict([params] * pushed.size, pushed)
        except ValueError as exc:
            return False, f"the surrogate cannot answer: {exc}"
        if np.any(p.extrapolating):
            reasons = sorted({r for rs in p.reasons for r in rs})
            return False, "outside the surrogate's training data: " + "; ".join(reasons)
        return True, ""

    def _surrogate_curve(self, params: PhantomParams, depth_max: float) -> Curve:
        depths = np.linspace(0.0, depth_max, 41)
        p = self.surrogate().predict([params] * depths.size, np.maximum(depths, 1e-6))
        cols = {"target_motion_mm": np.asarray(p.motion_mm), "target_u_mm": np.asarray(p.u_mm),
                "target_v_mm": np.asarray(p.v_mm), "target_w_mm": np.asarray(p.w_mm), "force_n": np.asarray(p.force_n)}
        cols["target_motion_3d_mm"] = np.sqrt(cols["target_u_mm"] ** 2 + cols["target_v_mm"] ** 2 + cols["target_w_mm"] ** 2)
        for c in cols.values():
            c[0] = 0.0
        return Curve(depths, cols, "surrogate")

    # --- FE ---------------------------------------------------------------------------------------------
    def _fe_config(self, depth_max: float) -> ModelConfig:
        cfg = self.config
        if depth_max > cfg.indentation_mm + 1e-9:  # deeper than configured: keep the step size
            steps = int(np.ceil(cfg.load_steps * depth_max / cfg.indentation_mm))
            cfg = cfg.replaced(indentation_mm=float(depth_max), load_steps=steps)
        return cfg

    def _fe_curve(self, params: PhantomParams, depth_max: float) -> Curve:
        from fem.model import simulate
        from sampling.store import ResultStore, failure_rows, result_rows, run_key

        cfg = self._fe_config(depth_max)
        key = run_key(params, cfg)
        if key in self._fe_curves:
            return self._fe_curves[key]
        store = ResultStore(self.cache) if self.cache is not None else None
        rows = None
        if store is not None:
            stored = store.run_rows(key)
            rows = stored[(stored["status"] == "ok") & (stored["step"] >= 1)].sort_values("step")
            if rows.empty and (stored["status"] == "failed").any():  # a failure is as reproducible as a result
                raise FEError(f"{stored['failure_reason'].iloc[-1]} (recorded in {self.cache})")
        if rows is None or rows.empty:
            t0 = time.perf_counter()
            try:
                result = simulate(params, cfg)
                reason = "" if result.status == "ok" else (result.failure_reason or "the FE run failed")
            except FEError as exc:
                reason = str(exc)
            self.fe_runs += 1
            self.fe_seconds += time.perf_counter() - t0
            if reason:
                if store is not None:
                    store.record(failure_rows(key, 0, params, cfg, reason, time.perf_counter() - t0))
                raise FEError(reason)
            rows = result_rows(key, 0, result)
            if store is not None:
                store.record(rows)
        # A timed run (viscoelastic) holds its last indentation: the curve is the loading, read on arrival.
        rows = rows[rows["indentation_mm"].cummax().diff().fillna(1.0).to_numpy() > 0]
        depth = np.concatenate([[0.0], rows["indentation_mm"].to_numpy(float)])
        cols = {c: np.concatenate([[0.0], rows[c].to_numpy(float)]) for c in (*MOTION_COLUMNS, "force_n")}
        rupture = next((e for e in cfg.effects if e.name == "rupture"), None)
        if rupture is not None:
            values = Rupture.resolve(rupture.params)
            # The force at puncture is the force threshold's, unless the strain's may have come first.
            at_force = values["threshold_n"] if math.isinf(values["strain_threshold"]) else math.nan
            depth, cols = puncture_knot(depth, cols, at_force, values["residual_fraction"])
        curve = Curve(depth, cols, "fe")
        self._fe_curves[key] = curve
        return curve

    # --- both ---------------------------------------------------------------------------------------------
    def curve(self, params: PhantomParams, depths: Sequence[float], motion_3d: bool = False) -> tuple[Curve, str]:
        """The motion curve covering ``depths`` and, if the FE answered under ``auto``, why not the surrogate."""
        depths = np.asarray(depths, dtype=float)
        depth_max = float(np.max(depths))
        if self.kind == "fe":
            return self._fe_curve(params, depth_max), ""
        covers, why = (False, "3D motion: the surrogate predicts the in-plane motion") if motion_3d else \
            self.surrogate_covers(params, depths)
        if covers:
            return self._surrogate_curve(params, depth_max), ""
        if self.kind == "surrogate":
            raise ValueError(f"model 'surrogate' cannot answer: {why}; use --model fe or auto")
        logger.info("FE for %s %s: %s", params.geometry, params.support, why)
        return self._fe_curve(params, max(depth_max, self.config.indentation_mm)), why


def predict_points(points: pd.DataFrame, phantoms: dict[str, PhantomParams],
                   predictor: Predictor) -> tuple[pd.DataFrame, dict[str, Curve]]:
    """The measurement points with ``predicted_mm``, ``predicted_force_n``, ``model`` and ``model_note`` added,
    and each phantom's curve."""
    out = points.copy()
    curves: dict[str, Curve] = {}
    out["predicted_mm"] = np.nan
    out["predicted_force_n"] = np.nan
    out["model"] = ""
    out["model_note"] = ""
    for pid, rows in out.groupby("phantom_id", sort=False):
        params = phantoms[pid]
        depths = rows["model_depth_mm"].to_numpy(float)
        try:
            curve, note = predictor.curve(params, depths, motion_3d=bool((rows["motion_kind"] == "3d").any()))
        except FEError as exc:
            out.loc[rows.index, "model"] = "failed"
            out.loc[rows.index, "model_note"] = f"the FE run failed: {exc}"
            continue
        column = np.where(rows["motion_kind"].to_numpy() == "3d", "target_motion_3d_mm", "target_motion_mm")
        pred = np.array([curve.at(np.array([d]), c)[0] for d, c in zip(depths, column)])
        if not np.isfinite(pred).all():
            out.loc[rows.index, "model"] = "failed"
            out.loc[rows.index, "model_note"] = "the model's curve has non-finite values"
            continue
        out.loc[rows.index, "predicted_mm"] = pred
        out.loc[rows.index, "predicted_force_n"] = curve.at(depths, "force_n")
        out.loc[rows.index, "model"] = curve.source
        out.loc[rows.index, "model_note"] = note
        curves[pid] = curve
    return out, curves


def fe_jobs(points: pd.DataFrame, phantoms: dict[str, PhantomParams], config: ModelConfig) -> list[tuple[PhantomParams, ModelConfig]]:
    """The FE runs ``predict_points`` makes for ``points`` with the FE model under ``config``."""
    pred = Predictor(config=config, kind="fe", cache=None)
    return [(phantoms[pid], pred._fe_config(float(rows["model_depth_mm"].max())))
            for pid, rows in points.groupby("phantom_id", sort=False)]


def prefetch(jobs: Sequence[tuple[PhantomParams, ModelConfig]], cache: Path | str | None, workers: int = 2,
             progress: bool = False) -> int:
    """Run the ``jobs`` that ``cache`` (a result store) does not hold yet on a pool of ``workers``
    processes (the campaign runner, failures recorded too); return how many ran. With one worker nothing
    is done here: the predictions run them as they need them."""
    from sampling.campaign import run_points
    from sampling.executors import ProcessPoolExecutor
    from sampling.store import ResultStore

    if cache is None or workers < 2 or not jobs:
        return 0
    pool = ProcessPoolExecutor(workers)
    try:
        summary = run_points(ResultStore(cache), list(jobs), None, pool, progress=progress)
    finally:
        pool.close()
    if summary.ran:
        logger.info("prefetched %d FE runs on %d processes (%d failed)", summary.ran, workers, summary.failed)
    return summary.ran
