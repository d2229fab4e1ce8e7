"""The trained surrogate: the ensemble plus everything that travels with it (scalings, conformal quantiles,
the trained space), saved without pickles and evaluated in NumPy (no PyTorch needed to predict).

Files of a saved model directory: ``weights.npz`` (the arrays, ``surrogate.ensemble``), ``surrogate.json``
(the rest) and optionally ``test_metrics.json``. A save writes a complete new directory beside the old one
and swaps it in by renames, so a reader (or a crash) sees the old model or the new one, never a mix.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fem.io import read_json, umask
from fem.params import PhantomParams
from surrogate.features import DEFAULT_FRICTION, LOG_FRICTION_EPS, TARGETS, feature_columns

NEW_INPUT_DEFAULTS = {"entry_mm": 0.0, "friction": DEFAULT_FRICTION}
"""Inputs added after models were trained, at the value those models assumed."""
from surrogate.ensemble import EnsembleWeights, WeightsError

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
WEIGHTS, META = "weights.npz", "surrogate.json"
LEGACY_WEIGHTS = "weights.pt"
"""PyTorch state dict of models saved before the NumPy path (read with PyTorch, ``weights_only=True``)."""
METRICS = "test_metrics.json"
"""Optional: the model's scores on its test campaigns, read into ``meta["test_metrics"]``."""
BOUND_SLACK = 0.02
"""A query within this fraction of a feature's span beyond the training data's range still counts as inside
(a space-filling design of the Table I box comes that close to its faces)."""
OFFSET_SIDES = ("negative", "positive")
"""The target's side of the indentor axis (offset < 0, >= 0): conformal cells of their own where calibrated."""


_USER_TERMS = {  # feature -> (what the user calls it, unit, feature value -> the user's value)
    "skin_thickness_mm": ("skin thickness", "mm", None),
    "log_skin_ratio": ("skin modulus", "MPa", "ratio"),
    "log_target_ratio": ("target modulus", "MPa", "ratio"),
    "target_diameter_mm": ("target diameter", "mm", None),
    "target_depth_mm": ("target depth", "mm", None),
    "offset_mm": ("target offset from the needle axis", "mm", None),
    "indentation_mm": ("indentation", "mm", None),
    "log_gel_modulus_kpa": ("gel modulus", "kPa", "exp"),
    "poisson_ratio": ("Poisson ratio", "", None),
    "support_removed_fraction": ("removed fraction of the back support", "", None),
    "entry_mm": ("needle entry", "mm from the reference line", None),
    "friction": ("indentor/skin friction coefficient", "", None),
    "log_friction": ("indentor/skin friction coefficient", "", "friction"),
    "is_hemisphere": ("geometry", "", "case"),
    "is_partial": ("support", "", "case"),
}


def _user_value(feature: str, value: float, row: dict[str, float]) -> float:
    kind = _USER_TERMS.get(feature, (feature, "", None))[2]
    if kind == "ratio":  # log(E / E_gel) -> E in MPa at this row's gel modulus
        return float(np.exp(value) * 1e-3 * np.exp(row["log_gel_modulus_kpa"]))
    if kind == "exp":
        return float(np.exp(value))
    if kind == "friction":
        return float(np.exp(value) - LOG_FRICTION_EPS)
    return float(value)


def _amount(value: float, unit: str, digits: int = 3) -> str:
    return f"{value:.{digits}g}" + (f" {unit}" if unit else "")


def outside_message(feature: str, value: float, low: float, high: float, row: dict[str, float]) -> str:
    """``skin modulus 50 MPa is outside the trained range 0.05 to 5 MPa``: the parameter in the user's unit."""
    label, unit, kind = _USER_TERMS.get(feature, (feature, "", None))
    if kind == "case":
        names = ("cube", "hemisphere") if feature == "is_hemisphere" else ("full", "partial")
        return f"{label} {names[int(value > 0.5)]}: this case was not in the model's training data"
    lo, hi = sorted((_user_value(feature, low, row), _user_value(feature, high, row)))
    where = " (at the given gel modulus)" if kind == "ratio" else ""
    return (f"{label} {_amount(_user_value(feature, value, row), unit)} is outside the trained range "
            f"{_amount(lo, '', 2)} to {_amount(hi, unit, 2)}{where}")


def fixed_message(feature: str, value: float, trained: float, row: dict[str, float]) -> str:
    """``Poisson ratio 0.45, but the model was trained at 0.3 only``."""
    label, unit, _ = _USER_TERMS.get(feature, (feature, "", None))
    return (f"{label} {_amount(_user_value(feature, value, row), unit)}, but the model was trained at "
            f"{_amount(_user_value(feature, trained, row), unit)} only")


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

    def __init__(self, weights: EnsembleWeights, meta: dict[str, Any]) -> None:
        self.weights = weights
        self.meta = meta
        self.features = tuple(meta["features"])
        self._x_mean = np.asarray(meta["x_mean"], dtype=np.float32)
        self._x_std = np.asarray(meta["x_std"], dtype=np.float32)
        self._y_mean = np.asarray(meta["y_mean"])
        self._y_std = np.asarray(meta["y_std"])
        self._lo = np.asarray(meta["bounds_low"])
        self._hi = np.asarray(meta["bounds_high"])
        # Inputs a model saved before they existed never saw vary: held at their defaults, so that a query at
        # another value is flagged rather than silently answered as if it were the default.
        known = set(self.features) | ({"friction"} if "log_friction" in self.features else set())
        self._fixed = {**{k: v for k, v in NEW_INPUT_DEFAULTS.items() if k not in known}, **dict(meta["fixed"])}
        if "log_friction" in self.features:
            self._fixed.pop("friction", None)
        self._floor = np.asarray(meta["spread_floor"])
        self._slack = BOUND_SLACK * np.abs(self._hi - self._lo)

    # --- raw ensemble ----------------------------------------------------------------------------------
    def members(self, X: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(E, n, n_targets) member predictions in target units for feature rows ``X`` (in cache-sized chunks)."""
        x = (np.asarray(X, dtype=np.float32) - self._x_mean) / self._x_std  # standardised in float32, as trained
        z = np.concatenate([self.weights.forward(x[i : i + chunk]) for i in range(0, max(x.shape[0], 1), chunk)], axis=1)
        return z * self._y_std + self._y_mean

    def mean_and_spread(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.members(X)
        return m.mean(axis=0), m.std(axis=0, ddof=1) + self._floor

    # --- queries -----------------------------------------------------------------------------------------
    def _features(self, cols: dict[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        allf = feature_columns(cols)
        return np.column_stack([allf[f] for f in self.features]), allf

    def input_range(self, case: str, column: str) -> tuple[float, float]:
        """The trained range of a query column that is a feature or maps onto one (``friction``); a column the
        model held fixed gives its value twice."""
        if column == "friction" and "log_friction" in self.features:
            lo, hi = self.case_range(case, "log_friction")
            return float(np.exp(lo) - LOG_FRICTION_EPS), float(np.exp(hi) - LOG_FRICTION_EPS)
        if column in self.features:
            return self.case_range(case, column)
        value = self._fixed.get(column, NEW_INPUT_DEFAULTS.get(column, float("nan")))
        return float(value), float(value)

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
        out = (X < lo - self._slack) | (X > hi + self._slack) | ~np.isfinite(X)  # NaN: an input no feature can take
        fixed_off = {name: np.abs(allf[name] - v) > 1e-9 * max(1.0, abs(v)) for name, v in self._fixed.items()}
        flagged = out.any(axis=1)
        for off in fixed_off.values():
            flagged |= off
        reasons: list[list[str]] = [[] for _ in range(X.shape[0])]
        for i in np.flatnonzero(flagged) if explain else ():  # strings only for the rows that need them
            row = {k: float(v[i]) for k, v in allf.items()}
            for j in np.flatnonzero(out[i]):
                reasons[i].append(outside_message(self.features[j], X[i, j], lo[i, j], hi[i, j], row))
            for name, off in fixed_off.items():
                if off[i]:
                    reasons[i].append(fixed_message(name, row[name], self._fixed[name], row))
        return flagged, reasons

    def extrapolation(self, cols: dict[str, Any], explain: bool = True) -> tuple[np.ndarray, list[list[str]]]:
        """Which rows of ``cols`` (as ``predict_columns`` takes them) lie outside the trained inputs, and why
        (``explain``), without running the network: the check alone, for inputs already predicted elsewhere."""
        X, allf = self._features(cols)
        return self._flags(X, allf, explain)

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
        """Write the model to ``directory`` as a whole: built in a temporary directory beside it (fsynced),
        then swapped in by two renames, so the directory holds the old model or the new one at any moment."""
        d = Path(directory)
        d.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=d.parent, prefix=f".{d.name}.new."))
        try:
            mode = 0o777 & ~umask()
            os.chmod(tmp, mode)
            meta = {k: v for k, v in self.meta.items() if k != "test_metrics"}
            doc = {"schema_version": SCHEMA_VERSION, "network": dict(self.weights.config), **meta}
            with open(tmp / WEIGHTS, "wb") as fh:
                self.weights.save(fh)
            (tmp / META).write_text(json.dumps(doc, indent=1))
            if "test_metrics" in self.meta:
                (tmp / METRICS).write_text(json.dumps(self.meta["test_metrics"], indent=1))
            for name in os.listdir(tmp):
                os.chmod(tmp / name, 0o666 & ~umask())
                _fsync(tmp / name)
            _fsync(tmp)
            _swap_in(tmp, d)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return d

    @classmethod
    def load(cls, directory: str | Path) -> Surrogate:
        d = recover(directory)
        if not d.is_dir():
            raise ModelFileError(f"model {d}: no such directory; a saved surrogate is a directory with {META} and {WEIGHTS}")
        weights_file = d / WEIGHTS if (d / WEIGHTS).is_file() else d / LEGACY_WEIGHTS
        for path in (d / META, weights_file):
            if not path.is_file():
                raise ModelFileError(f"model {d}: {path.name if path.name == META else WEIGHTS} is missing; "
                                     f"a saved surrogate has {META} and {WEIGHTS}")
        try:
            meta = read_json(d / META)
        except ValueError as exc:
            raise ModelFileError(f"model {d}: {exc}") from None
        if not isinstance(meta, dict):
            raise ModelFileError(f"model {d}: {META} holds {type(meta).__name__}; expected a JSON object")
        if meta.get("schema_version") != SCHEMA_VERSION:
            raise ModelFileError(f"model {d}: schema_version {meta.get('schema_version')!r}; this version reads {SCHEMA_VERSION}")
        config = meta.get("network")
        if not isinstance(config, dict):
            raise ModelFileError(f"model {d}: {META} has no network configuration")
        try:
            weights = (EnsembleWeights.load(weights_file, config) if weights_file.name == WEIGHTS
                       else _legacy_weights(weights_file, config))
        except WeightsError as exc:
            raise ModelFileError(f"model {d}: {exc}") from None
        meta = {k: v for k, v in meta.items() if k not in ("schema_version", "network")}
        if (d / METRICS).is_file():
            try:
                meta["test_metrics"] = read_json(d / METRICS)
            except ValueError as exc:
                raise ModelFileError(f"model {d}: {exc}") from None
        missing = [k for k in ("features", "x_mean", "x_std", "y_mean", "y_std", "bounds_low", "bounds_high", "fixed",
                               "spread_floor", "conformal_q", "level") if k not in meta]
        if missing:
            raise ModelFileError(f"model {d}: {META} lacks {missing[0]!r}")
        try:
            return cls(weights, meta)
        except (TypeError, ValueError, KeyError) as exc:
            raise ModelFileError(f"model {d}: {META} is inconsistent ({type(exc).__name__}: {exc})") from None


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _swap_in(new: Path, target: Path) -> None:
    """Put the complete directory ``new`` at ``target`` in one step where the system allows it.

    Linux exchanges the two directories atomically (``renameat2`` with ``RENAME_EXCHANGE``); elsewhere the
    old directory is renamed aside first, and ``recover`` puts it back if a crash came between the renames."""
    if target.exists() and _exchange(new, target):
        _fsync(target.parent)
        shutil.rmtree(new, ignore_errors=True)  # ``new`` now holds the old model
        return
    old = None
    if target.exists():  # a name of this save's own: two saves at once never share it
        old = target.with_name(f".{target.name}.old.{os.getpid()}.{new.name.rsplit('.', 1)[-1]}")
        os.rename(target, old)
    os.rename(new, target)
    _fsync(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where that is not available."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return rc == 0


def recover(directory: str | Path) -> Path:
    """A model directory left absent by a crash between ``save``'s two renames gets its old model back."""
    d = Path(directory)
    if d.exists():
        return d
    olds = sorted(d.parent.glob(f".{d.name}.old.*"), key=lambda p: p.stat().st_mtime) if d.parent.is_dir() else []
    if olds:
        try:
            os.rename(olds[-1], d)
            logger.warning("model %s: restored the previous model after an interrupted save", d)
        except OSError:  # a save finishing meanwhile put the new model there first
            pass
    return d


def _legacy_weights(path: Path, config: dict[str, Any]) -> EnsembleWeights:
    """Weights of a model saved as a PyTorch state dict (before ``weights.npz``); needs PyTorch."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        raise WeightsError(f"{path.name}: a PyTorch state dict, and PyTorch is not installed") from None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any failure here means a corrupt file
        raise WeightsError(f"{path.name} could not be loaded ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict):
        raise WeightsError(f"{path.name}: holds {type(state).__name__}; expected a state dict")
    return EnsembleWeights.from_state(config, {k: v.numpy() for k, v in state.items()})
