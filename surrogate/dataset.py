"""Training data from FE campaigns: one row per (run, load step), features and targets as the model sees them.

Features are the Table I parameters with the moduli as log ratios to the gel (displacements depend on
modulus ratios only: scaling every modulus leaves them unchanged), the indentation depth, and the case
(geometry, support) as indicators. A parameter that a campaign varied beyond Table I (gel modulus, Poisson
ratio, removed support fraction) joins the features when it varies in the data; one that never varies is
recorded with its value, and a query that differs from it is extrapolating.

Targets are normalised by the indentation depth, where the linear model makes them nearly constant:
``log(U / delta)`` for the in-plane target motion ``U``, ``u / delta`` and ``v / delta`` for its lateral and
axial components, and ``log(F / delta)`` for the force. Out-of-plane motion is zero by the phantoms'
mirror symmetry and is not learned.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from surrogate.features import BASE_FEATURES, OPTIONAL_FEATURES, TARGETS, feature_columns

logger = logging.getLogger(__name__)

MIN_RUNS = 20
"""Fewer successful runs than this is not a training set."""


def feature_frame(df: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(feature_columns({c: df[c].to_numpy() for c in df.columns}), index=df.index)


def target_frame(df: pd.DataFrame) -> pd.DataFrame:
    d = df["indentation_mm"].astype(float)
    out = pd.DataFrame(index=df.index)
    out["log_motion_per_mm"] = np.log(df["target_motion_mm"].astype(float) / d)
    out["u_per_mm"] = df["target_u_mm"].astype(float) / d
    out["v_per_mm"] = df["target_v_mm"].astype(float) / d
    out["log_force_per_mm"] = np.log(df["force_n"].astype(float) / d)
    return out


@dataclass(frozen=True)
class Dataset:
    """Features, targets and the run each row belongs to."""

    X: np.ndarray
    Y: np.ndarray
    run: np.ndarray
    """(n_rows,) the campaign key of each row's run."""
    features: tuple[str, ...]
    fixed: dict[str, float]
    """Candidate features that did not vary, with their value."""
    campaigns: tuple[str, ...]
    data_hash: str
    fit_only: np.ndarray | None = None
    """(n_rows,) True for the rows of runs that may only be fitted, never validate or calibrate (``split_runs``);
    None: none."""
    fit_only_campaigns: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = self.X.shape[0]
        if self.X.ndim != 2 or self.X.shape[1] != len(self.features):
            raise ValueError(f"Dataset.X: shape {self.X.shape}; expected (n, {len(self.features)}) for features {self.features}")
        if self.Y.shape != (n, len(TARGETS)) or self.run.shape != (n,):
            raise ValueError(f"Dataset: X has {n} rows but Y has shape {self.Y.shape} and run {self.run.shape}; "
                             f"expected ({n}, {len(TARGETS)}) and ({n},)")
        if self.fit_only is not None and np.shape(self.fit_only) != (n,):
            raise ValueError(f"Dataset.fit_only: shape {np.shape(self.fit_only)}; expected ({n},)")

    @property
    def n_runs(self) -> int:
        return int(np.unique(self.run).size)


def from_tables(tables: Sequence[pd.DataFrame], names: Sequence[str], features: Sequence[str] | None = None,
                fit_only: Sequence[str] = ()) -> Dataset:
    """A dataset from campaign tables (``sampling.campaign.load_table``), dropping failed runs.

    ``features`` fixes the feature list (to evaluate a trained model on other campaigns); by default it is
    the base features plus the optional ones that vary in the data. The runs of the campaigns named in
    ``fit_only`` may only be fitted (``Dataset.fit_only``).
    """
    if not tables:
        raise ValueError("dataset: no campaign tables given")
    if isinstance(fit_only, str):
        raise TypeError(f"fit_only: a sequence of campaign names, not the string {fit_only!r}")
    if len(names) != len(tables):
        raise ValueError(f"dataset: {len(tables)} tables but {len(names)} names")
    unknown = sorted(set(fit_only) - set(names))
    if unknown:
        raise ValueError(f"--fit-only: {', '.join(unknown)} is not one of the training campaigns ({', '.join(names)})")
    df = pd.concat([t.assign(_fit_only=name in fit_only) for t, name in zip(tables, names)], ignore_index=True)
    df = df[df["status"] == "ok"]
    n_runs = df["key"].nunique() if len(df) else 0
    if n_runs < MIN_RUNS:
        raise ValueError(f"dataset: {n_runs} successful runs in {', '.join(names)}; at least {MIN_RUNS} are needed")
    F, T = feature_frame(df), target_frame(df)
    bad = ~np.isfinite(F.to_numpy()).all(axis=1) | ~np.isfinite(T.to_numpy()).all(axis=1)
    if bad.any():
        keys = df.loc[bad, "key"].unique()
        raise ValueError(f"dataset: {int(bad.sum())} rows of {len(keys)} runs hold NaN or non-positive values "
                         f"(first: {keys[0]}); fix or drop those runs")
    if features is None:
        varying = [c for c in OPTIONAL_FEATURES if F[c].nunique() > 1]
        features = list(BASE_FEATURES) + varying
    fixed = {c: float(F[c].iloc[0]) for c in F.columns if c not in features and F[c].nunique() == 1}
    digest = hashlib.sha256(pd.util.hash_pandas_object(df[["key", "step"]], index=False).values.tobytes()).hexdigest()[:16]
    marked = df["_fit_only"].to_numpy(dtype=bool)
    return Dataset(F[list(features)].to_numpy(), T[list(TARGETS)].to_numpy(), df["key"].to_numpy(), tuple(features),
                   fixed, tuple(names), digest, marked if marked.any() else None,
                   tuple(n for n in names if n in fit_only))


def split_runs(run: np.ndarray, fractions: Sequence[float], seed: int, fit_only: np.ndarray | None = None) -> list[np.ndarray]:
    """Row masks that split the runs (never the rows of one run) by ``fractions`` (summing to 1), the first
    part the training one. The runs of the rows marked ``fit_only`` all go to the training part and the
    others are split as if those were absent (the same seed splits them the same way whatever is added)."""
    only = np.zeros(run.shape[0], bool) if fit_only is None else np.asarray(fit_only, dtype=bool)
    keys = np.unique(run[~only])
    both = np.intersect1d(keys, run[only])
    if both.size:
        raise ValueError(f"split: run {both[0]} is both in a fit-only campaign and in another ({both.size} such runs)")
    rng = np.random.default_rng(seed)
    rng.shuffle(keys)
    edges = np.round(np.cumsum([0.0, *fractions]) * keys.size).astype(int)
    parts = [np.isin(run, keys[a:b]) & ~only for a, b in zip(edges[:-1], edges[1:])]
    parts[0] |= only
    return parts
