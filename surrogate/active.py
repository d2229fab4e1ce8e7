"""Active learning: add FE runs where the ensemble disagrees most, then retrain.

Query by committee (Seung, Opper & Sompolinsky 1992) with the deep ensemble as the committee: a pool of
scrambled Sobol' candidates in each space the model's training campaigns sampled is scored by the members'
spread of ``log(U / delta)`` (a relative spread of the target motion) over the trained indentation depths. A
batch is picked by one of three rules (``RULES``), each with its reduction over depth (``SCORES``):

- ``covering`` (default, :func:`pick_covering`): the disagreement a run would remove from the whole pool,
  the spread read as a prior sd with a Matérn correlation over the spacing of the design, picked greedily
  with the covariance updated after each pick (integrated-variance reduction, Cohn 1996). The variance is
  integrated over depth too (the root mean square of the spread over the depths of ``SCORES``), as the
  variance a run removes is integrated over the pool and the test weighs every recorded depth alike. With the
  largest spread over depth instead, one depth decided: in a study over the cube and the hemisphere the
  hemisphere's shallowest (its spread there twice the cube's, the same at the other depths:
  ``scripts/surrogate_diagnostics.py --spread-model``), which took 31 of the first 32 picks (``scripts/active_learning.py --cases cube_full hemisphere``, tag al4). The integrated
  score did not cure that: 51 of 64 picks still went to the hemisphere, whose error fell a little faster than
  with random points while the cube's rose well above random sampling's (tag al5); on the cube alone the two
  scores did about as well as each other. On the cube with the refinements fit-only (``surrogate.train``; tag
  al6, 5 designs, 5 training seeds, 128 runs) its median and p95 errors were below random points' in every
  design (ratios 0.885 and 0.867), its largest error in 3 of 5 (0.97; the integrated score weighs a region by the
  volume it holds, so the box's corners get few runs) (runs/reports/active_learning/al6_five_designs; the first 3
  designs against a maximin LHS too: runs/reports/active_learning/);
- ``mixed`` (:func:`pick_covering` with ``minimax_every=2``): every other pick the largest variance left after
  the batch's earlier picks, aimed at that largest error. Measured (tag al7, 2 designs, 5 seeds, 128 runs:
  runs/reports/active_learning/al7_mixed) it made the largest error worse, not better: 3.71 % against random
  points' 1.81 % (covering, al6, on the same designs: 2.26 %), its p95 too (0.94 against 0.81 %); the
  largest test errors are not where the ensemble disagrees most. Nor did a committee of bootstrap members
  (``TrainConfig.bootstrap``, whose spread also says where runs are thin) find them: with it the covering rule
  did worse than with the plain ensemble (tag al8, 3 designs: at 128 runs median and p95 below random points'
  in 2 of 3 designs, ratios 0.93 and 0.95; the largest error 1.33x theirs: runs/reports/active_learning/al8_bagged);
  the largest error of design 0 is one test run's, at low skin modulus, thick skin and a shallow target (a corner
  of the box), where every committee tried is confidently wrong (``scripts/worst_test_runs.py``:
  runs/reports/active_learning/al8_bagged/worst_test_runs.txt);
- ``peak`` (:func:`pick_batch`): the largest spreads, each pick damping the scores of candidates near it and
  the training runs damping theirs from the start (``score * (1 - exp(-(r / r0)^2))`` with ``r`` the
  unit-cube distance to the nearest pick or run). Measured against random points
  (``scripts/active_learning.py``), its batches piled onto the faces of the box (two thirds of the picks
  within a tenth of a face in some dimensions, against a fifth for a space-filling design) and it did not
  beat them.

The pool's seed defaults to one drawn from the model's data hash, so that successive rounds see different
candidates. The picks are stored in the refinement campaign's manifest: a rerun of an interrupted
refinement resumes the same points even if the model has changed since.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.distance import cdist
from scipy.stats import qmc

from sampling.designs import Design
from sampling.space import ParameterSpace
from surrogate.dataset import TARGETS
from surrogate.model import Surrogate

logger = logging.getLogger(__name__)

DESIGN_NAME = "refine"


def depths_of(model: Surrogate, k: int = 3) -> np.ndarray:
    """``k`` indentation depths spanning the model's trained range."""
    j = model.features.index("indentation_mm")
    lo, hi = float(model.meta["bounds_low"][j]), float(model.meta["bounds_high"][j])
    return np.linspace(lo, hi, k)


def disagreement(model: Surrogate, space: ParameterSpace, unit: np.ndarray, depths: Sequence[float], reduce: str = "max") -> np.ndarray:
    """Per unit-cube row, the ensemble's spread (member std) of ``log(U / delta)``: the largest over ``depths``
    (``reduce="max"``) or its root mean square over them (``"rms"``)."""
    if reduce not in ("max", "rms"):
        raise ValueError(f"reduce: got {reduce!r}; allowed: 'max', 'rms'")
    values = space.from_unit(unit)
    cols = space.phantom_columns(values)
    n = values.shape[0]
    rep = {k: np.tile(v, len(depths)) for k, v in cols.items()}
    rep["indentation_mm"] = np.repeat(np.asarray(depths, dtype=float), n)
    X, _ = model._features(rep)
    members = model.members(X)[:, :, TARGETS.index("log_motion_per_mm")]  # (E, n * k)
    spread = members.std(axis=0, ddof=1).reshape(len(depths), n)
    return spread.max(axis=0) if reduce == "max" else np.sqrt(np.mean(spread**2, axis=0))


def _damping(unit: np.ndarray, points: np.ndarray, r0: float) -> np.ndarray:
    """``1 - exp(-(r / r0)^2)`` with ``r`` each row's distance to the nearest of ``points``."""
    if points.size == 0:
        return np.ones(unit.shape[0])
    r2 = np.min(((unit[:, None, :] - points[None, :, :]) ** 2).sum(axis=2), axis=1)
    return 1.0 - np.exp(-r2 / r0**2)


def ball_radius(n: int, d: int) -> float:
    """The radius of a ball holding ``1 / n`` of the unit cube in ``d`` dimensions: the region one of ``n``
    evenly spread runs answers for."""
    return (math.gamma(d / 2 + 1) / (math.pi ** (d / 2) * n)) ** (1.0 / d)


def pick_covering(unit: np.ndarray, score: np.ndarray, n: int, radius: float, block: np.ndarray | None = None,
                  minimax_every: int = 0) -> np.ndarray:
    """Indices of ``n`` rows chosen greedily by the disagreement they would remove from the whole pool.

    The ensemble's spread ``s`` is read as a prior standard deviation with a Matérn-3/2 correlation of length
    ``radius`` between pool points, ``C(x, x') = s(x) s(x') k(r)`` (rough enough that two runs side by side
    tell little more than one: with a Gaussian correlation they would fix a slope and look informative); a run at ``c`` removes
    ``sum_x C(x, c)^2 / C(c, c)`` of the pool's total variance (the integrated-variance reduction of kriging,
    Cohn 1996), and the covariance is updated as if it had been observed (``C -= C[:, c] C[c, :] / C(c, c)``)
    before the next pick, so a batch neither repeats itself nor crowds one region. Unlike the peak of the
    spread, this weighs a candidate by how much of the parameter space shares its uncertainty, so the batch
    does not pile onto the faces of the box, where a space-filling test set puts few points and a small
    ensemble's spread is highest. ``block`` (one label per row) keeps the correlation within a space.

    With ``minimax_every = k > 0`` every ``k``-th pick is instead the candidate whose variance, after the batch's
    earlier picks, is the largest (greedy minimax: it aims at the largest error, where the covering's integral
    counts the box's corners and faces by the little volume they hold); the covariance is updated alike."""
    if minimax_every < 0:
        raise ValueError(f"minimax_every: got {minimax_every}; 0 (never) or a positive period")
    if n > unit.shape[0]:
        raise ValueError(f"--n: asked for {n} points from a pool of {unit.shape[0]}; enlarge --pool")
    s = np.asarray(score, dtype=np.float64)
    if not (np.isfinite(s).all() and s.max() > 0):
        raise ValueError("refine: the ensemble's spread is not finite and positive over the pool (a degenerate model?)")
    block = np.zeros(unit.shape[0], int) if block is None else np.asarray(block)
    covs = []
    for b in np.unique(block):
        rows = np.flatnonzero(block == b)
        r = math.sqrt(3.0) * cdist(unit[rows], unit[rows]) / radius
        covs.append((rows, s[rows, None] * s[None, rows] * (1.0 + r) * np.exp(-r)))
    nugget = 1e-6 * float(np.max(s)) ** 2
    chosen: list[int] = []
    for i in range(n):
        minimax = minimax_every > 0 and i % minimax_every == minimax_every - 1
        best = (-np.inf, 0, 0)
        for k, (rows, C) in enumerate(covs):
            gain = np.diag(C).copy() if minimax else np.einsum("ij,ij->j", C, C) / (np.diag(C) + nugget)
            gain[np.isin(rows, chosen)] = -np.inf
            j = int(np.argmax(gain))
            if gain[j] > best[0]:
                best = (float(gain[j]), k, j)
        _, k, j = best
        rows, C = covs[k]
        col = C[:, j].copy()
        C -= np.outer(col, col) / (col[j] + nugget)
        chosen.append(int(rows[j]))
    return np.asarray(chosen)


def pick_batch(unit: np.ndarray, score: np.ndarray, n: int, radius: float | None = None,
               existing: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``n`` rows chosen greedily by ``score``, damped near earlier picks and near ``existing``
    points (the training data) within ``radius`` (default: half the spacing of all those points spread
    evenly over the unit cube)."""
    if n > unit.shape[0]:
        raise ValueError(f"--n: asked for {n} points from a pool of {unit.shape[0]}; enlarge --pool")
    have = np.empty((0, unit.shape[1])) if existing is None else np.asarray(existing, dtype=float)
    r0 = radius if radius is not None else 0.5 * (n + have.shape[0]) ** (-1.0 / unit.shape[1])
    damp = _damping(unit, have, r0)
    chosen: list[int] = []
    for _ in range(n):
        eff = score * damp
        eff[chosen] = -np.inf
        i = int(np.argmax(eff))
        chosen.append(i)
        r2 = np.sum((unit - unit[i]) ** 2, axis=1)
        damp = np.minimum(damp, 1.0 - np.exp(-r2 / r0**2))
    return np.asarray(chosen)


@dataclass(frozen=True)
class Selection:
    """The refinement batch: one design per space, and the scores that chose it."""

    designs: tuple[Design, ...]
    scores: tuple[np.ndarray, ...]
    pool_max: float
    pool_median: float
    rule: str = "covering"

    @property
    def n(self) -> int:
        return sum(d.n for d in self.designs)

    def points(self) -> list[Any]:
        return [p for d in self.designs for p in d.points()]


RULES = ("covering", "mixed", "peak")
"""How a batch is picked: ``covering`` (:func:`pick_covering`, the default), ``mixed`` (the covering rule with every
other pick the largest remaining variance, ``minimax_every=2``: a batch of one is the covering rule's; over several
spaces the largest variance is compared across them, so the minimax picks go first to the space whose ensemble
disagrees most) or ``peak`` (:func:`pick_batch`)."""
SCORES = {"covering": ("rms", 5), "mixed": ("rms", 5), "peak": ("max", 3)}
"""Each rule's reduction of the spread over depth and the number of depths spanning the trained range. A
refinement's manifest records it (``score``); one without a record was scored by the largest over 3 depths."""


def select(model: Surrogate, spaces: Sequence[ParameterSpace], n: int, pool: int = 4096, seed: int = 0,
           existing: Sequence[np.ndarray] | None = None, rule: str = "covering") -> Selection:
    """Pick ``n`` FE points over ``spaces`` (together) where the ensemble disagrees most: by ``rule``
    (``RULES``), the disagreement each pick removes from the pool (``covering``; ``mixed``: every other pick the
    largest disagreement left after the earlier picks), or the peaks of the
    disagreement, away from each other and from ``existing`` (per space, the unit-cube rows of the runs
    already in the training data; ``peak``)."""
    if n < 1:
        raise ValueError(f"--n: got {n}; at least 1 point")
    if rule not in RULES:
        raise ValueError(f"--rule: got {rule!r}; allowed: {', '.join(RULES)}")
    reduce, k_depths = SCORES[rule]
    depths = depths_of(model, k_depths)
    units, scores, owner = [], [], []
    have = [np.empty((0, s.d)) for s in spaces] if existing is None else [np.asarray(e, dtype=float) for e in existing]
    for k, space in enumerate(spaces):
        unit = qmc.Sobol(space.d, scramble=True, rng=seed + k).random(pool)
        units.append(unit)
        scores.append(disagreement(model, space, unit, depths, reduce))
        owner.append(np.full(pool, k))
    if len({s.d for s in spaces}) != 1:
        raise ValueError("refine: the campaigns' spaces have different dimensions; refine them one at a time (--campaign)")
    unit_all, score_all, owner_all = np.vstack(units), np.concatenate(scores), np.concatenate(owner)
    # Distances only count within one space: a pick in the hemisphere does not damp the cube.
    offset = 10.0 * owner_all[:, None]
    have_all = np.vstack([np.hstack([h, np.full((h.shape[0], 1), 10.0 * k)]) for k, h in enumerate(have)])
    n_have = max(h.shape[0] for h in have)
    if rule in ("covering", "mixed"):
        picks = pick_covering(unit_all, score_all, n, ball_radius(n + n_have, unit_all.shape[1]), block=owner_all,
                              minimax_every=2 if rule == "mixed" else 0)
    else:
        picks = pick_batch(np.hstack([unit_all, offset]), score_all, n, radius=0.5 * (n + n_have) ** (-1.0 / unit_all.shape[1]),
                           existing=have_all)
    designs, chosen_scores = [], []
    for k, space in enumerate(spaces):
        mine = picks[owner_all[picks] == k]
        if mine.size:
            designs.append(Design(DESIGN_NAME, space, unit_all[mine], seed=seed, options={"pool": pool}))
            chosen_scores.append(score_all[mine])
    logger.info("refine: picked %d of %d candidates; spread of the picks %.3g..%.3g (pool median %.3g, max %.3g)", n,
                unit_all.shape[0], min(s.min() for s in chosen_scores), max(s.max() for s in chosen_scores),
                float(np.median(score_all)), float(score_all.max()))
    return Selection(tuple(designs), tuple(chosen_scores), float(score_all.max()), float(np.median(score_all)), rule)


def spaces_of(campaigns: Sequence[str], root: Path) -> list[ParameterSpace]:
    """The parameter spaces (with their model configs) that the named campaigns sampled."""
    from sampling.store import ResultStore

    spaces = []
    for name in campaigns:
        manifest = ResultStore(Path(root) / name).manifest()
        if manifest is None:
            raise ValueError(f"--campaign: no campaign {name!r} under {root}")
        if "space" not in manifest:
            raise ValueError(f"--campaign: campaign {name!r} has no parameter space in its manifest (a refinement "
                             "campaign itself?); name the campaigns that sampled a space")
        from fem.params import ModelConfig

        space = ParameterSpace.from_dict(manifest["space"]).with_config(ModelConfig.from_dict(manifest["config"]))
        if space not in spaces:
            spaces.append(space)
    return spaces


def existing_units(space: ParameterSpace, tables: Sequence[Any]) -> np.ndarray:
    """Unit-cube rows of the runs in ``tables`` (campaign tables) that belong to ``space``'s case."""
    import pandas as pd

    df = pd.concat(list(tables), ignore_index=True)
    df = df[(df["geometry"] == space.base.geometry) & (df["support"] == space.base.support)].drop_duplicates("key")
    if df.empty:
        return np.empty((0, space.d))
    return np.clip(space.to_unit(df[list(space.names)].to_numpy(dtype=float)), 0.0, 1.0)


def manifest_of(selection: Selection, model_ref: str, base: Sequence[str]) -> dict[str, Any]:
    return {"design": DESIGN_NAME, "seed": selection.designs[0].seed, "space": None, "config": None,
            "model": model_ref, "base_campaigns": list(base), "rule": selection.rule,
            "score": "{} of the spread over {} depths".format(*SCORES[selection.rule]),
            "designs": [d.to_dict() for d in selection.designs],
            "scores": [s.tolist() for s in selection.scores]}


def stored_selection(manifest: dict[str, Any]) -> Selection:
    """The batch an earlier (perhaps interrupted) refinement picked, from its manifest."""
    designs = tuple(Design.from_dict(d) for d in manifest["designs"])
    scores = tuple(np.asarray(s) for s in manifest["scores"])
    return Selection(designs, scores, float("nan"), float("nan"), manifest.get("rule", "peak"))
