"""The trained surrogate: the ensemble plus everything that travels with it (scalings, conformal quantiles,
the trained space), saved without pickles and loaded with ``torch.load(weights_only=True)``.

Files of a saved model directory: ``weights.pt`` (the state dict) and ``surrogate.json`` (the rest).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fem.io import atomic_write_text
from fem.params import PhantomParams
from surrogate.dataset import TARGETS, feature_columns
from surrogate.network import EnsembleMLP

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
WEIGHTS, META = "weights.pt", "surrogate.json"
METRICS = "test_metrics.json"
"""Optional: the model's scores on its test campaigns, read into ``meta["test_metrics"]``."""
BOUND_SLACK = 0.02
"""A query within this fraction of a feature's span beyond the training data's range still counts as inside
(a space-filling design of the Table I box comes that close to its faces)."""
OFFSET_SIDES = ("negative", "positive")
"""The target's side of the indentor axis (offset < 0, >= 0): conformal cells of their own where calibrated."""


class ModelFileError(ValueError):
    """A model directory that is missing, incomplete or corrupt."""


@dataclass
class Prediction:
    """Per query: target motion (in-plane magnitude) with its interval, components (lateral ``u``, axial ``v``
    into the phantom, out-of-plane ``w``) with theirs, force, and flags. Intervals are the calibrated
    (split-conformal) ones at ``level``."""

    motion_mm: np.ndarray
    motion_lo_mm: np.ndarray
    motion_hi_mm: np.ndarray
    u_mm: np.ndarray
    v_mm: np.ndarray
    w_mm: np.ndarray
    force_n: np.ndarray
    force_lo_n: np.ndarray
    force_hi_n: np.ndarray
    extrapolating: np.ndarray
    u_lo_mm: np.ndarray
    u_hi_mm: np.ndarray
    v_lo_mm: np.ndarray
    v_hi_mm: np.ndarray
    reasons: list[list[str]] = field(default_factory=list)
    level: float = 0.9

    @property
    def displacement_mm(self) -> np.ndarray:
        return np.stack([self.u_mm, self.v_mm, self.w_mm], axis=-1)


class Surrogate:
    """Predict FE target motion and force for phantoms and indentation depths, with a calibrated interval."""

    def __init__(self, net: EnsembleMLP, meta: dict[str, Any]) -> None:
        self.net = net.eval()
        self.meta = meta
        self.features = tuple(meta["features"])
        self._x_mean = torch.tensor(meta["x_mean"], dtype=torch.float32)
        self._x_std = torch.tensor(meta["x_std"], dtype=torch.float32)
        self._y_mean = np.asarray(meta["y_mean"])
        self._y_std = np.asarray(meta["y_std"])
        self._lo = np.asarray(meta["bounds_low"])
        self._hi = np.asarray(meta["bounds_high"])
        self._fixed = dict(meta["fixed"])
        self._floor = np.asarray(meta["spread_floor"])
        self._slack = BOUND_SLACK * np.abs(self._hi - self._lo)

    # --- raw ensemble ----------------------------------------------------------------------------------
    def members(self, X: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(E, n, n_targets) member predictions in target units for feature rows ``X`` (in cache-sized chunks)."""
        with torch.inference_mode():
            x = (torch.as_tensor(X, dtype=torch.float32) - self._x_mean) / self._x_std
            z = torch.cat([self.net(x[i : i + chunk]) for i in range(0, max(x.shape[0], 1), chunk)], dim=1).numpy()
        return z * self._y_std + self._y_mean

    def mean_and_spread(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.members(X)
        return m.mean(axis=0), m.std(axis=0, ddof=1) + self._floor

    # --- queries -----------------------------------------------------------------------------------------
    def _features(self, cols: dict[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        allf = feature_columns(cols)
        return np.column_stack([allf[f] for f in self.features]), allf

    def case_range(self, case: str, feature: str) -> tuple[float, float]:
        """The trained range of ``feature`` for ``case`` (``"cube_partial"``...), else the pooled range."""
        j = self.features.index(feature)
        b = self.meta.get("case_bounds", {}).get(case)
        return (b["low"][j], b["high"][j]) if b else (self._lo[j], self._hi[j])

    def _bounds(self, allf: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per row, the trained box of its case (models saved before per-case bounds: the pooled box)."""
        n = allf["indentation_mm"].size
        lo, hi = np.tile(self._lo, (n, 1)), np.tile(self._hi, (n, 1))
        for case, b in self.meta.get("case_bounds", {}).items():
            rows = self._case_rows(allf, case)
            lo[rows], hi[rows] = b["low"], b["high"]
        return lo, hi

    @staticmethod
    def _case_rows(allf: dict[str, np.ndarray], case: str) -> np.ndarray:
        geometry, support = case.split("_")
        return ((allf["is_hemisphere"] > 0) == (geometry == "hemisphere")) & ((allf["is_partial"] > 0) == (support == "partial"))

    def _flags(self, X: np.ndarray, allf: dict[str, np.ndarray], explain: bool = True) -> tuple[np.ndarray, list[list[str]]]:
        lo, hi = self._bounds(allf)
        out = (X < lo - self._slack) | (X > hi + self._slack)
        fixed_off = {name: np.abs(allf[name] - v) > 1e-9 * max(1.0, abs(v)) for name, v in self._fixed.items()}
        flagged = out.any(axis=1)
        for off in fixed_off.values():
            flagged |= off
        reasons: list[list[str]] = [[] for _ in range(X.shape[0])]
        for i in np.flatnonzero(flagged) if explain else ():  # strings only for the rows that need them
            for j in np.flatnonzero(out[i]):
                reasons[i].append(f"{self.features[j]}={X[i, j]:.4g} outside the trained range [{lo[i, j]:.4g}, {hi[i, j]:.4g}]")
            for name, off in fixed_off.items():
                if off[i]:
                    reasons[i].append(f"{name}={allf[name][i]:.4g} but the model was trained at {self._fixed[name]:.4g} only")
        return flagged, reasons

    def predict_columns(self, cols: dict[str, Any], explain: bool = True) -> Prediction:
        """Predict for columns of PhantomParams fields plus ``indentation_mm`` (arrays of equal length).

        ``explain=False`` skips the reasons (the flags are still set): faster for large batches."""
        X, allf = self._features(cols)
        mu, sd = self.mean_and_spread(X)
        q = self._quantiles(allf)
        d = allf["indentation_mm"]
        lo, hi = mu - q * sd, mu + q * sd
        iu, iv, il, iff = (TARGETS.index(t) for t in ("u_per_mm", "v_per_mm", "log_motion_per_mm", "log_force_per_mm"))
        extrap, reasons = self._flags(X, allf, explain)
        return Prediction(
            motion_mm=np.exp(mu[:, il]) * d,
            motion_lo_mm=np.exp(lo[:, il]) * d,
            motion_hi_mm=np.exp(hi[:, il]) * d,
            u_mm=mu[:, iu] * d,
            v_mm=mu[:, iv] * d,
            w_mm=np.zeros_like(d),
            force_n=np.exp(mu[:, iff]) * d,
            force_lo_n=np.exp(lo[:, iff]) * d,
            force_hi_n=np.exp(hi[:, iff]) * d,
            extrapolating=extrap,
            u_lo_mm=lo[:, iu] * d,
            u_hi_mm=hi[:, iu] * d,
            v_lo_mm=lo[:, iv] * d,
            v_hi_mm=hi[:, iv] * d,
            reasons=reasons,
            level=float(self.meta["level"]),
        )

    def predict(self, params: PhantomParams | list[PhantomParams], indentation_mm: float | np.ndarray) -> Prediction:
        """Predict for one phantom at one or more depths, or for several phantoms (one depth each, or all
        at one depth)."""
        plist = [params] if isinstance(params, PhantomParams) else list(params)
        depth = np.atleast_1d(np.asarray(indentation_mm, dtype=float))
        if len(plist) == 1 and depth.size > 1:
            plist = plist * depth.size
        elif depth.size == 1:
            depth = np.full(len(plist), depth[0])
        elif depth.size != len(plist):
            raise ValueError(f"indentation_mm: {depth.size} depths for {len(plist)} phantoms; give one, or one each")
        if (depth <= 0).any() or not np.isfinite(depth).all():
            raise ValueError(f"indentation_mm: got {depth[(depth <= 0) | ~np.isfinite(depth)][0]!r}; allowed: a number > 0")
        cols = {f: [getattr(p, f) for p in plist] for f in PhantomParams.__dataclass_fields__}
        cols["indentation_mm"] = depth
        return self.predict_columns(cols)

    def _quantiles(self, allf: dict[str, np.ndarray]) -> np.ndarray:
        """Per-row conformal quantiles: the row's case if it was calibrated, else the pooled one."""
        per_case = self.meta["conformal_q"]
        pooled = np.asarray(per_case["all"])
        q = np.tile(pooled, (allf["indentation_mm"].size, 1))
        for case, value in per_case.items():
            if case != "all":
                q[self._case_rows(allf, case)] = value
        bands = self.meta.get("conformal_q_bands")
        if bands:  # per case and depth band, where calibrated
            band = np.searchsorted(np.asarray(self.meta["conformal_bands_mm"]), allf["indentation_mm"], side="right")
            for case, per_band in bands.items():
                rows = self._case_rows(allf, case)
                q[rows] = np.asarray(per_band)[band[rows]]
            # per case, band and side of the indentor axis (models calibrated before the sides: none)
            negative = np.asarray(allf["offset_mm"]) < 0
            for case, per_side in self.meta.get("conformal_q_sides", {}).items():
                rows = self._case_rows(allf, case)
                for name, on_side in zip(OFFSET_SIDES, (negative, ~negative)):
                    sel = rows & on_side
                    q[sel] = np.asarray(per_side[name])[band[sel]]
        return q

    # --- files -------------------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{WEIGHTS}.tmp"
        torch.save(self.net.state_dict(), tmp)
        tmp.replace(d / WEIGHTS)
        atomic_write_text(d / META, json.dumps({"schema_version": SCHEMA_VERSION, "network": self.net.config, **self.meta}, indent=1))
        return d

    @classmethod
    def load(cls, directory: str | Path) -> Surrogate:
        d = Path(directory)
        for name in (META, WEIGHTS):
            if not (d / name).is_file():
                raise ModelFileError(f"model {d}: {name} is missing; a saved surrogate has {META} and {WEIGHTS}")
        try:
            meta = json.loads((d / META).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ModelFileError(f"model {d}: {META} is not valid JSON ({exc})") from exc
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise ModelFileError(f"model {d}: schema_version {meta.get('schema_version')!r}; this version reads {SCHEMA_VERSION}")
        try:
            state = torch.load(d / WEIGHTS, map_location="cpu", weights_only=True)
            net = EnsembleMLP(**meta["network"])
            net.load_state_dict(state)
        except Exception as exc:  # noqa: BLE001 - any failure here means a corrupt file
            raise ModelFileError(f"model {d}: {WEIGHTS} could not be loaded ({type(exc).__name__}: {exc})") from exc
        if not all(bool(torch.isfinite(t).all()) for t in net.state_dict().values()):
            raise ModelFileError(f"model {d}: {WEIGHTS} holds non-finite weights")
        meta = {k: v for k, v in meta.items() if k not in ("schema_version", "network")}
        if (d / METRICS).is_file():
            try:
                meta["test_metrics"] = json.loads((d / METRICS).read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise ModelFileError(f"model {d}: {METRICS} is not valid JSON ({exc})") from exc
        return cls(net, meta)
