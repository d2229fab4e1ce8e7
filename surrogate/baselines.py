"""Baselines for the neural surrogate, trained on the same ``Dataset`` and predicting the same targets.

Two reference models that the ensemble must beat or match on error (issue 5):

- ``GPBaseline``: a Gaussian process per target column (Rasmussen & Williams 2006, *Gaussian Processes for
  Machine Learning*, MIT Press, ISBN 0-262-18253-X), with a scaled anisotropic (ARD) squared-exponential
  kernel plus white noise, its hyperparameters fitted by maximum marginal likelihood on standardised
  features. Exact GP regression costs O(n^3), so more rows than ``max_rows`` are subsampled by whole runs.
- ``PolynomialBaseline``: ridge regression on polynomial features of the standardised inputs.

Both predict in target units (the columns of ``Dataset.Y``, ``surrogate.dataset.TARGETS``) and share one
interface, ``Baseline``: ``name``, ``features`` and ``predict(X) -> (mean, std or None)``.

>>> import numpy as np
>>> from surrogate.dataset import Dataset
>>> rng = np.random.default_rng(0)
>>> X = rng.uniform(-1, 1, (200, 2))
>>> Y = np.column_stack([X[:, 0] + X[:, 1] ** 2, X[:, 0] * X[:, 1], X[:, 0], X[:, 1]])
>>> data = Dataset(X, Y, np.repeat(np.arange(40), 5), ("a", "b"), {}, ("demo",), "0")
>>> poly = PolynomialBaseline.fit(data, degree=2)
>>> mean, std = poly.predict(np.array([[0.5, 0.5]]))
>>> mean.round(3).tolist(), std
([[0.75, 0.25, 0.5, 0.5]], None)
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.linear_model import Ridge
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import PolynomialFeatures, StandardScaler

from surrogate.dataset import Dataset

logger = logging.getLogger(__name__)

LENGTH_SCALE_BOUNDS = (1e-2, 1e3)
"""ARD length scales, in units of the standardised features."""
NOISE_BOUNDS = (1e-8, 1e-1)
"""White-noise variance, in units of the normalised target (FE targets are nearly noise-free)."""


class Baseline(Protocol):
    """What every baseline offers: a name, its feature names, and a prediction in target units."""

    name: str
    features: tuple[str, ...]

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]: ...


def _check_data(data: Dataset, what: str) -> None:
    if not isinstance(data, Dataset):
        raise TypeError(f"{what}.fit: data is a {type(data).__name__}; expected a surrogate.dataset.Dataset")
    if data.X.ndim != 2 or data.Y.ndim != 2 or data.X.shape[0] != data.Y.shape[0] or data.X.shape[0] == 0:
        raise ValueError(f"{what}.fit: X {data.X.shape} and Y {data.Y.shape}; expected (n, d) and (n, k) with n > 0")


def _check_X(X: np.ndarray, features: tuple[str, ...], what: str) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1 and X.size == len(features):
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != len(features):
        raise ValueError(f"{what}.predict: X has shape {X.shape}; expected (n, {len(features)}) with columns {', '.join(features)}")
    return X


def thin_steps(run: np.ndarray, steps_per_run: int) -> np.ndarray:
    """A row mask keeping at most ``steps_per_run`` rows of each run, evenly spaced in the run's row order.

    Parameters
    ----------
    run
        (n_rows,) the run of each row.
    steps_per_run
        Most rows to keep per run; a run with fewer keeps them all.

    Returns
    -------
    numpy.ndarray
        (n_rows,) boolean mask.
    """
    keep = np.zeros(run.shape[0], dtype=bool)
    order = np.argsort(run, kind="stable")
    starts = np.flatnonzero(np.r_[True, run[order][1:] != run[order][:-1]])
    for a, b in zip(starts, np.r_[starts[1:], run.shape[0]]):
        rows = order[a:b]
        keep[rows[np.unique(np.round(np.linspace(0, rows.size - 1, min(steps_per_run, rows.size))).astype(int))]] = True
    return keep


def subsample_runs(run: np.ndarray, max_rows: int, seed: int) -> np.ndarray:
    """A row mask keeping whole runs, drawn in a seeded random order, while the rows stay within ``max_rows``.

    At least one run is kept, even if it alone has more rows than ``max_rows``.

    Parameters
    ----------
    run
        (n_rows,) the run of each row.
    max_rows
        Most rows to keep.
    seed
        Seed of the run order (``numpy.random.default_rng``).

    Returns
    -------
    numpy.ndarray
        (n_rows,) boolean mask.
    """
    keys, counts = np.unique(run, return_counts=True)
    order = np.random.default_rng(seed).permutation(keys.size)
    n_keep = max(1, int(np.searchsorted(np.cumsum(counts[order]), max_rows, side="right")))
    return np.isin(run, keys[order[:n_keep]])


@dataclass(frozen=True)
class GPBaseline:
    """One Gaussian process per target, ``C * RBF(ARD) + White``, on standardised features.

    Features that are constant in the training rows carry no information and are left out of the kernel
    (``active``); the others each get their own length scale.
    """

    features: tuple[str, ...]
    scaler: StandardScaler
    active: np.ndarray
    """(n_features,) boolean: the features the kernel sees."""
    gps: tuple[GaussianProcessRegressor, ...]
    n_rows: int
    n_runs: int
    name: str = "gaussian_process"

    @classmethod
    def fit(cls, data: Dataset, max_rows: int = 3000, seed: int = 0, steps_per_run: int | None = None) -> GPBaseline:
        """Fit the processes on ``data``, subsampling whole runs when it has more than ``max_rows`` rows.

        The rows of one run (its load steps) differ in the depth only, and the depth-normalised targets
        hardly depend on it, so they are nearly repeated points: ``steps_per_run`` thins each run first, which
        lets more runs into the same ``max_rows``.

        Parameters
        ----------
        data
            The training set.
        max_rows
            Most rows to fit on (exact GP regression costs O(n^3) in time and O(n^2) in memory).
        seed
            Seed of the run subsample and of the optimiser's restarts.
        steps_per_run
            Keep at most this many rows (evenly spaced) of each run before subsampling runs; ``None`` keeps
            every row.

        Returns
        -------
        GPBaseline
        """
        _check_data(data, "GPBaseline")
        if isinstance(max_rows, bool) or not isinstance(max_rows, (int, np.integer)) or max_rows < 1:
            raise ValueError(f"GPBaseline.fit: max_rows={max_rows!r}; allowed: an integer >= 1")
        X, Y, run = data.X, data.Y, data.run
        if steps_per_run is not None:
            if isinstance(steps_per_run, bool) or not isinstance(steps_per_run, (int, np.integer)) or steps_per_run < 1:
                raise ValueError(f"GPBaseline.fit: steps_per_run={steps_per_run!r}; allowed: None or an integer >= 1")
            keep = thin_steps(run, int(steps_per_run))
            logger.info("GP baseline: keeping %d of each run's rows, %d rows of %d", steps_per_run, int(keep.sum()), X.shape[0])
            X, Y, run = X[keep], Y[keep], run[keep]
        if X.shape[0] > max_rows:
            keep = subsample_runs(run, max_rows, seed)
            logger.info("GP baseline: %d rows of %d runs exceed max_rows=%d; fitting on %d rows of %d runs drawn with seed %d",
                        X.shape[0], np.unique(run).size, max_rows, int(keep.sum()), np.unique(run[keep]).size, seed)
            X, Y, run = X[keep], Y[keep], run[keep]
        scaler = StandardScaler().fit(X)
        active = X.std(axis=0) > 0
        if not active.any():
            raise ValueError("GPBaseline.fit: every feature is constant in the training rows; nothing to regress on")
        Z = scaler.transform(X)[:, active]
        gps = []
        for j in range(Y.shape[1]):
            kernel = (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(Z.shape[1]), LENGTH_SCALE_BOUNDS)
                      + WhiteKernel(1e-5, NOISE_BOUNDS))
            gp = GaussianProcessRegressor(kernel, normalize_y=True, random_state=seed)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                gp.fit(Z, Y[:, j])
            for w in caught:
                logger.info("GP baseline, target %d: %s", j, w.message)
            logger.debug("GP baseline, target %d: kernel %s, log marginal likelihood %.4g", j, gp.kernel_, gp.log_marginal_likelihood_value_)
            gps.append(gp)
        return cls(tuple(data.features), scaler, active, tuple(gps), int(X.shape[0]), int(np.unique(run).size))

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and standard deviation (including the fitted noise) for feature rows ``X``.

        Parameters
        ----------
        X
            (n, n_features) rows with columns in ``features`` order.

        Returns
        -------
        mean, std
            (n, n_targets) each, in target units.
        """
        Z = self.scaler.transform(_check_X(X, self.features, "GPBaseline"))[:, self.active]
        out = [gp.predict(Z, return_std=True) for gp in self.gps]
        return np.column_stack([m for m, _ in out]), np.column_stack([s for _, s in out])


@dataclass(frozen=True)
class PolynomialBaseline:
    """Ridge regression on polynomial features of the standardised inputs, all targets at once."""

    features: tuple[str, ...]
    pipeline: Pipeline
    degree: int
    name: str = "polynomial"

    @classmethod
    def fit(cls, data: Dataset, degree: int = 3, alpha: float = 1e-6) -> PolynomialBaseline:
        """Fit ``StandardScaler -> PolynomialFeatures(degree) -> Ridge(alpha)`` on ``data``.

        Parameters
        ----------
        data
            The training set.
        degree
            Total degree of the polynomial (1 is the linear model).
        alpha
            Ridge penalty on the coefficients of the standardised features.

        Returns
        -------
        PolynomialBaseline
        """
        _check_data(data, "PolynomialBaseline")
        if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < 1:
            raise ValueError(f"PolynomialBaseline.fit: degree={degree!r}; allowed: an integer >= 1")
        if not np.isfinite(alpha) or alpha < 0:
            raise ValueError(f"PolynomialBaseline.fit: alpha={alpha!r}; allowed: a number >= 0")
        pipe = make_pipeline(StandardScaler(), PolynomialFeatures(degree, include_bias=False), Ridge(alpha=alpha))
        pipe.fit(data.X, data.Y)
        n_terms = pipe[1].n_output_features_
        if n_terms >= data.X.shape[0]:
            logger.warning("polynomial baseline: %d terms for %d rows; the fit is underdetermined (ridge keeps it unique)",
                           n_terms, data.X.shape[0])
        return cls(tuple(data.features), pipe, int(degree))

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, None]:
        """Mean for feature rows ``X`` (no uncertainty: the second item is ``None``).

        Parameters
        ----------
        X
            (n, n_features) rows with columns in ``features`` order.

        Returns
        -------
        mean, None
            (n, n_targets) in target units, and ``None``.
        """
        X = _check_X(X, self.features, "PolynomialBaseline")
        return np.asarray(self.pipeline.predict(X)).reshape(X.shape[0], -1), None
