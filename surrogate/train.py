"""Training of the ensemble with early stopping, and its split-conformal calibration.

The training campaign's runs are split (by run, never by row) into a training part, a validation part for
early stopping, and a calibration part for the conformal quantiles; the test campaigns are never seen here.
Split-conformal prediction (Vovk et al. 2005; Angelopoulos & Bates 2021, arXiv:2107.07511) with the
ensemble spread as the scale: the score ``|y - mean| / spread`` of the calibration rows gives the quantile
``q`` such that ``mean +- q spread`` covers the chosen level, per case and pooled.

Campaigns whose points a model picked (active learning's refinements) are fit-only: their runs all go to the
training part. The conformal guarantee needs calibration rows exchangeable with the test rows, and a point
picked where the ensemble disagrees most is not (nor does it stand in for the test set in early stopping);
the other runs are split as if the fit-only ones were absent, so a refinement adds to the training part and
leaves the validation and calibration runs where they were.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch

from surrogate.dataset import TARGETS, Dataset, split_runs
from surrogate.model import OFFSET_SIDES, Surrogate
from surrogate.network import EnsembleMLP, to_weights

logger = logging.getLogger(__name__)

DEPTH_BANDS_MM = (1.0, 2.5)
"""Edges of the depth bands calibrated separately (shallow, middle, deep)."""
MIN_CELL_RUNS = 10
"""Calibration runs a cell needs for its own quantile; a thinner cell takes the next coarser one's."""
CASES = {"cube_full": (0.0, 0.0), "cube_partial": (0.0, 1.0), "hemisphere_full": (1.0, 0.0), "hemisphere_partial": (1.0, 1.0)}


@dataclass(frozen=True)
class TrainConfig:
    members: int = 5
    width: int = 128
    depth: int = 3
    lr: float = 3e-3
    weight_decay: float = 1e-6
    batch: int = 512
    max_epochs: int = 2500
    patience: int = 200
    seed: int = 0
    level: float = 0.9
    split: tuple[float, float, float] = (0.75, 0.10, 0.15)
    threads: int = 0
    """Torch threads (0: torch's default)."""
    split_seed: int | None = None
    """Seed of the split by run (None: ``seed``); fixed, it keeps the validation and calibration runs while the
    initialisation's seed varies."""
    bootstrap: bool = False
    """Each member fits its own bootstrap resample of the training runs (bagging, Breiman 1996: a run drawn ``m``
    times weighs ``m`` times in that member's loss, one not drawn is left out of it), so that the members' spread
    also says where the data are thin, not only how the initialisation scatters; the committee of active learning
    (``scripts/active_learning.py --bagged``). Validation and calibration runs are the same as without it. The
    loss stays the mean over a batch's rows, left-out ones counting zero (a weight's expectation is 1, so the loss
    has the unbagged scale on average; a batch's own weight sum varies)."""

    def __post_init__(self) -> None:
        if not (0.5 <= self.level < 1.0):
            raise ValueError(f"TrainConfig.level: got {self.level!r}; allowed [0.5, 1)")
        if len(self.split) != 3 or abs(sum(self.split) - 1.0) > 1e-9 or min(self.split) <= 0:
            raise ValueError(f"TrainConfig.split: got {self.split!r}; three positive fractions summing to 1")


def _case_of(X: np.ndarray, features: tuple[str, ...]) -> np.ndarray:
    h, p = X[:, features.index("is_hemisphere")], X[:, features.index("is_partial")]
    names = np.empty(X.shape[0], dtype=object)
    for name, (ch, cp) in CASES.items():
        names[(h == ch) & (p == cp)] = name
    return names


def split_seed(cfg: TrainConfig | dict) -> int:
    """The seed of a training's split by run (a ``TrainConfig`` or a model's recorded ``train_config``)."""
    c = cfg if isinstance(cfg, dict) else asdict(cfg)
    return c["seed"] if c.get("split_seed") is None else c["split_seed"]


def conformal_quantile(scores: np.ndarray, level: float) -> np.ndarray:
    """Per column, the ``ceil((n + 1) level) / n`` empirical quantile of ``scores`` (n, k)."""
    n = scores.shape[0]
    k = min(n, math.ceil((n + 1) * level))
    return np.sort(scores, axis=0)[k - 1]


def bootstrap_weights(runs: np.ndarray, members: int, seed: int) -> torch.Tensor:
    """(members, rows): for each member, how many times the run of each row was drawn in a resample of the runs
    with replacement (rows of one run move together: its depths are one FE run's)."""
    names, inverse = np.unique(runs, return_inverse=True)
    rng = np.random.default_rng([seed, 0xBA6])
    counts = np.stack([np.bincount(rng.integers(0, names.size, names.size), minlength=names.size) for _ in range(members)])
    return torch.tensor(counts[:, inverse], dtype=torch.float32)


def train(data: Dataset, cfg: TrainConfig = TrainConfig(), on_epoch: Callable[[int, float, float], None] | None = None) -> tuple[Surrogate, dict]:
    """Fit the ensemble on ``data``; return the calibrated surrogate and the training history."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    with torch.random.fork_rng():  # seeded initialisation without touching the caller's generator
        torch.manual_seed(cfg.seed)
        return _train(data, cfg, on_epoch)


def _train(data: Dataset, cfg: TrainConfig, on_epoch: Callable[[int, float, float], None] | None) -> tuple[Surrogate, dict]:
    tr, va, ca = split_runs(data.run, cfg.split, split_seed(cfg), data.fit_only)
    if min(np.unique(data.run[m]).size for m in (tr, va, ca)) < 2:
        fit = f" ({np.unique(data.run[data.fit_only]).size} of them fit-only)" if data.fit_only is not None else ""
        raise ValueError(f"train: {data.n_runs} runs{fit} are too few to split into training, validation and calibration")
    x_mean, x_std = data.X[tr].mean(axis=0), data.X[tr].std(axis=0)
    x_std = np.where(x_std > 0, x_std, 1.0)
    y_mean, y_std = data.Y[tr].mean(axis=0), data.Y[tr].std(axis=0)
    y_std = np.where(y_std > 0, y_std, 1.0)

    def tensors(mask):  # noqa: ANN001, ANN202
        return (torch.tensor((data.X[mask] - x_mean) / x_std, dtype=torch.float32),
                torch.tensor((data.Y[mask] - y_mean) / y_std, dtype=torch.float32))

    (xt, yt), (xv, yv) = tensors(tr), tensors(va)
    net = EnsembleMLP(xt.shape[1], yt.shape[1], cfg.members, cfg.width, cfg.depth)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=cfg.patience // 4, min_lr=cfg.lr * 1e-3)
    gen = torch.Generator().manual_seed(cfg.seed)
    n, E = xt.shape[0], cfg.members
    weights = bootstrap_weights(data.run[tr], E, cfg.seed) if cfg.bootstrap else None
    best, best_state, since, history = math.inf, None, 0, {"train_loss": [], "val_loss": []}
    tic = time.perf_counter()
    for epoch in range(cfg.max_epochs):
        net.train()
        perms = torch.stack([torch.randperm(n, generator=gen) for _ in range(E)])  # each member its own order
        total = 0.0
        for start in range(0, n, cfg.batch):
            idx = perms[:, start : start + cfg.batch]
            err2 = (net(xt[idx]) - yt[idx]) ** 2
            loss = torch.mean(err2 if weights is None else weights.gather(1, idx)[..., None] * err2)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * idx.shape[1]
        net.eval()
        with torch.no_grad():
            val = torch.mean((net(xv) - yv) ** 2).item()
        train_loss = total / n
        history["train_loss"].append(train_loss)
        history["val_loss"].append(val)
        sched.step(val)
        if on_epoch is not None:
            on_epoch(epoch, train_loss, val)
        if val < best * (1 - 1e-4):
            best, since = val, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            since += 1
            if since >= cfg.patience:
                break
    if best_state is None:
        raise ValueError("train: the validation loss was never finite; check the data and the learning rate")
    net.load_state_dict(best_state)
    history.update(epochs=epoch + 1, best_val_loss=best, train_s=time.perf_counter() - tic)
    logger.info("trained %d members for %d epochs in %.0f s; best validation MSE %.3g (standardised)", E, epoch + 1, history["train_s"], best)

    cases = _case_of(data.X, data.features)
    meta = {
        "features": list(data.features),
        "targets": list(TARGETS),
        "x_mean": x_mean.tolist(),
        "x_std": x_std.tolist(),
        "y_mean": y_mean.tolist(),
        "y_std": y_std.tolist(),
        "spread_floor": (1e-4 * y_std).tolist(),
        "bounds_low": data.X[tr].min(axis=0).tolist(),
        "bounds_high": data.X[tr].max(axis=0).tolist(),
        "fixed": data.fixed,
        "cases_trained": {c: bool((cases[tr] == c).any()) for c in CASES},
        "case_bounds": {c: {"low": data.X[tr][cases[tr] == c].min(axis=0).tolist(), "high": data.X[tr][cases[tr] == c].max(axis=0).tolist()}
                        for c in CASES if (cases[tr] == c).any()},
        "campaigns": list(data.campaigns),
        "fit_only_campaigns": list(data.fit_only_campaigns),
        "data_hash": data.data_hash,
        "level": cfg.level,
        "train_config": asdict(cfg),
        "history": {"epochs": history["epochs"], "best_val_loss": best, "train_s": history["train_s"]},
        "conformal_q": {},
    }
    model = Surrogate(to_weights(net), meta)
    calibrate(model, data, ca, cfg.level)
    return model, history


def calibrate(model: Surrogate, data: Dataset, ca: np.ndarray, level: float) -> None:
    """Split-conformal quantiles from the calibration rows ``ca`` into ``model.meta`` (Mondrian cells, each
    falling back to the next coarser one when it holds fewer than ``MIN_CELL_RUNS`` runs): pooled; per case;
    per case and depth band (``DEPTH_BANDS_MM``), since the ensemble's spread is not equally honest at every
    depth (contact onset on the hemisphere); and per case, band and side of the indentor axis
    (``OFFSET_SIDES``), since a removed support on one side breaks the mirror symmetry: a quantile pooled over
    both sides covered the positive offsets of the partial-support cube at 87 % and the negative ones at 95 %
    of its calibration rows, so a test drawn from one side only was under-covered."""
    meta = model.meta
    cases = _case_of(data.X, data.features)
    mu, sd = model.mean_and_spread(data.X[ca])
    scores = np.abs(data.Y[ca] - mu) / sd
    depth = data.X[ca][:, data.features.index("indentation_mm")]
    band = np.searchsorted(DEPTH_BANDS_MM, depth, side="right")
    side = (data.X[ca][:, data.features.index("offset_mm")] >= 0).astype(int) if "offset_mm" in data.features else None
    runs = data.run[ca]

    def quantile(rows: np.ndarray, fallback: list[float]) -> list[float]:
        return conformal_quantile(scores[rows], level).tolist() if np.unique(runs[rows]).size >= MIN_CELL_RUNS else fallback

    meta["conformal_q"] = {"all": conformal_quantile(scores, level).tolist()}
    meta["conformal_bands_mm"] = list(DEPTH_BANDS_MM)
    meta["conformal_q_bands"] = {}
    meta["conformal_q_sides"] = {}
    for c in CASES:
        rows = cases[ca] == c
        if np.unique(runs[rows]).size < MIN_CELL_RUNS:
            continue
        meta["conformal_q"][c] = quantile(rows, meta["conformal_q"]["all"])
        per_band = [quantile(rows & (band == b), meta["conformal_q"][c]) for b in range(len(DEPTH_BANDS_MM) + 1)]
        meta["conformal_q_bands"][c] = per_band
        if side is not None:
            meta["conformal_q_sides"][c] = {name: [quantile(rows & (band == b) & (side == k), per_band[b]) for b in range(len(per_band))]
                                            for k, name in enumerate(OFFSET_SIDES)}
    meta["calibration_rows"] = int(ca.sum())
