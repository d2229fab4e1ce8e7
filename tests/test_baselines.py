"""The baselines fit a smooth known function of 9 features, held out by run, and share one interface."""

import logging

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from surrogate.baselines import GPBaseline, PolynomialBaseline, subsample_runs, thin_steps
from surrogate.dataset import Dataset, split_runs

N_RUNS, STEPS = 60, 5
FEATURES = tuple(f"x{i}" for i in range(8)) + ("depth_mm",)


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """Small matrices: BLAS threads only add overhead, and stall badly on a busy machine."""
    with threadpool_limits(1):
        yield


def truth(X: np.ndarray) -> np.ndarray:
    """Four smooth targets of 9 features, each depending strongly on a few and weakly on the rest."""
    x, d = X[:, :8], X[:, 8]
    weak = 0.05 * x[:, 4:].sum(axis=1)
    return np.column_stack([
        np.sin(x[:, 0]) + 0.5 * x[:, 1] ** 2 + weak + 0.02 * d,
        0.3 * x[:, 0] * x[:, 2] + np.exp(0.5 * x[:, 3]) - weak,
        np.cos(0.8 * x[:, 1]) - 0.4 * x[:, 2] + 0.01 * d ** 2,
        x[:, 0] + 0.2 * x[:, 3] ** 3 + 0.1 * x[:, 1] * d,
    ])


@pytest.fixture(scope="module")
def data() -> Dataset:
    """60 runs of 5 rows. Each row is its own draw (in an FE run only the depth changes between rows; with
    48 distinct training phantoms a cubic in 9 features, 219 terms, would not be determined)."""
    rng = np.random.default_rng(7)
    depth = np.tile(np.linspace(1.2, 6.0, STEPS), N_RUNS)
    X = np.column_stack([rng.uniform(-1.0, 1.0, (N_RUNS * STEPS, 8)), depth])
    run = np.repeat([f"run{i:02d}" for i in range(N_RUNS)], STEPS)
    return Dataset(X, truth(X), run, FEATURES, {}, ("synthetic",), "0")


def subset(data: Dataset, mask: np.ndarray) -> Dataset:
    return Dataset(data.X[mask], data.Y[mask], data.run[mask], data.features, data.fixed, data.campaigns, data.data_hash)


@pytest.fixture(scope="module")
def split(data):
    train, test = split_runs(data.run, (0.8, 0.2), seed=3)
    return subset(data, train), subset(data, test)


@pytest.fixture(scope="module")
def fitted(split):
    train, _ = split
    return {"gp": GPBaseline.fit(train, seed=0), "poly": PolynomialBaseline.fit(train)}


def r2(y: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 1.0 - ((y - f) ** 2).sum(axis=0) / ((y - y.mean(axis=0)) ** 2).sum(axis=0)


@pytest.mark.parametrize("kind", ["gp", "poly"], ids=["gaussian_process", "polynomial"])
def test_fits_held_out_runs(fitted, split, kind):
    model = fitted[kind]
    _, test = split
    mean, std = model.predict(test.X)
    assert mean.shape == test.Y.shape
    assert (r2(test.Y, mean) > 0.99).all(), r2(test.Y, mean)
    if kind == "gp":
        assert std.shape == test.Y.shape
        assert (std > 0).all()
    else:
        assert std is None


@pytest.mark.parametrize("kind", ["gp", "poly"], ids=["gaussian_process", "polynomial"])
def test_interface(fitted, kind):
    model = fitted[kind]
    assert model.features == FEATURES
    assert isinstance(model.name, str) and model.name
    mean, _ = model.predict(np.zeros(len(FEATURES)))  # one row given flat
    assert mean.shape == (1, 4)
    with pytest.raises(ValueError, match=r"expected \(n, 9\)"):
        model.predict(np.zeros((3, 8)))


def test_gp_subsamples_whole_runs(data, caplog):
    max_rows = 93
    with caplog.at_level(logging.INFO, logger="surrogate.baselines"):
        gp = GPBaseline.fit(data, max_rows=max_rows, seed=1)
    assert gp.n_rows <= max_rows
    assert gp.n_rows == STEPS * gp.n_runs == 90
    assert "exceed max_rows=93" in caplog.text
    mean, std = gp.predict(data.X[:7])
    assert mean.shape == std.shape == (7, 4)


def test_subsample_runs_is_deterministic_and_keeps_runs(data):
    a = subsample_runs(data.run, 50, seed=4)
    assert a.sum() == 50
    kept = np.unique(data.run[a])
    assert np.isin(data.run, kept).sum() == a.sum()  # no run is cut
    assert (subsample_runs(data.run, 50, seed=4) == a).all()
    assert not (subsample_runs(data.run, 50, seed=5) == a).all()
    assert subsample_runs(data.run, 2, seed=0).sum() == STEPS  # at least one run, whole


def test_thin_steps(data):
    keep = thin_steps(data.run, 2)
    assert keep.sum() == 2 * N_RUNS
    assert set(np.unique(data.X[keep, 8])) == {1.2, 6.0}  # the first and last step of each run
    assert thin_steps(data.run, 50).all()


@pytest.mark.parametrize(
    ("fit", "kwargs", "match"),
    [
        (GPBaseline.fit, {"max_rows": 0}, "max_rows=0"),
        (GPBaseline.fit, {"steps_per_run": 0}, "steps_per_run=0"),
        (PolynomialBaseline.fit, {"degree": 0}, "degree=0"),
        (PolynomialBaseline.fit, {"alpha": -1.0}, "alpha=-1.0"),
    ],
    ids=["max_rows", "steps_per_run", "degree", "alpha"],
)
def test_bad_arguments(data, fit, kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit(data, **kwargs)
