"""A campaign: every point of a design through the FE model, resumable, on any executor.

The driver (this process) hands the pending runs to the executor and stores each result the moment it
comes back, so an interrupted campaign loses at most the runs in flight; rerun, it skips every stored key.
A failed run (mesh generation, solver, or anything else) is stored with its reason and the campaign goes on.
Each campaign call is one MLflow run (see ``sampling.tracking``).
"""

from __future__ import annotations

import logging
import time
import traceback
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from fem.errors import FEError
from fem.params import ModelConfig, PhantomParams
from fem.result import MODEL_VERSION, FEResult
from sampling.executors import Executor, InProcessExecutor
from sampling.progress import progress_bar
from sampling.store import ResultStore, failure_rows, result_rows, run_key

logger = logging.getLogger(__name__)


def evaluate(task: tuple[int, str, dict, dict]) -> dict[str, Any]:
    """Run one FE point (in whatever process the executor chose); never raises."""
    index, key, params_doc, config_doc = task
    tic = time.perf_counter()
    try:
        from fem.model import simulate

        result = simulate(PhantomParams.from_dict(params_doc), ModelConfig.from_dict(config_doc))
        return {"index": index, "key": key, "result": result.to_dict(), "reason": "", "wall_s": time.perf_counter() - tic}
    except FEError as exc:
        reason = f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a campaign records every failure and goes on
        reason = f"internal error {type(exc).__name__}: {exc} | {traceback.format_exc(limit=3)!r}"
    return {"index": index, "key": key, "result": None, "reason": reason, "wall_s": time.perf_counter() - tic}


@dataclass
class CampaignSummary:
    name: str
    total: int
    already_done: int
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    run_wall_s: list[float] = field(default_factory=list)

    @property
    def mean_run_s(self) -> float:
        return sum(self.run_wall_s) / len(self.run_wall_s) if self.run_wall_s else float("nan")


def run_points(
    store: ResultStore,
    points: Sequence[tuple[PhantomParams, ModelConfig]],
    manifest: dict[str, Any] | None,
    executor: Executor | None = None,
    *,
    progress: bool = False,
    compact_every: int = 25,
    tracker: Any = None,
) -> CampaignSummary:
    """Evaluate every point not yet in ``store``; return what was done. ``manifest=None``: a store of runs
    that is not one campaign (a cache shared by many callers), so no manifest is written or checked."""
    executor = executor or InProcessExecutor()
    # One writer per store: a campaign refuses a second one; a shared cache (no manifest) waits its turn.
    with store.writer(wait=manifest is None):
        return _run_points(store, points, manifest, executor, progress, compact_every, tracker)


def _run_points(store: ResultStore, points: Sequence[tuple[PhantomParams, ModelConfig]], manifest: dict[str, Any] | None,
                executor: Executor, progress: bool, compact_every: int, tracker: Any) -> CampaignSummary:
    keys = [run_key(p, c) for p, c in points]
    if manifest is not None:
        store.ensure_manifest({**manifest, "n": len(points), "model_version": MODEL_VERSION, "keys": keys})
    done = store.done_keys()
    pending, seen = [], set(done)
    for i, ((p, c), key) in enumerate(zip(points, keys)):
        if key not in seen:
            seen.add(key)
            pending.append((i, key, p.to_dict(), c.to_dict()))
    summary = CampaignSummary(store.name, len(set(keys)), len(set(keys) & done))
    logger.info("campaign %s: %d points, %d stored, %d to run on %r", store.name, len(points), summary.already_done, len(pending), executor)
    by_task = {t[0]: t for t in pending}
    tic = time.perf_counter()
    bar = progress_bar(len(pending), enabled=progress, desc=f"campaign {store.name}")
    try:
        for _, out in executor.map_unordered(evaluate, pending):
            index, key = out["index"], out["key"]
            if out["result"] is not None:
                rows = result_rows(key, index, FEResult.from_dict(out["result"]))
            else:
                _, _, pdoc, cdoc = by_task[index]
                rows = failure_rows(key, index, PhantomParams.from_dict(pdoc), ModelConfig.from_dict(cdoc), out["reason"], out["wall_s"])
                summary.failed += 1
                logger.warning("campaign %s: point %d failed: %s", store.name, index, out["reason"][:300])
            store.record(rows)
            summary.ran += 1
            summary.run_wall_s.append(out["wall_s"])
            bar.update(1)
            bar.set_postfix(failed=summary.failed)
            if tracker is not None:
                tracker.progress(summary)
            if summary.ran % compact_every == 0:
                store.compact()
    finally:
        bar.close()
        store.compact()
        summary.wall_s = time.perf_counter() - tic
    return summary


def status(store: ResultStore) -> dict[str, Any]:
    """Done / failed / pending counts of a campaign, with the failures' reasons."""
    manifest = store.manifest()
    if manifest is None:
        raise ValueError(f"campaign {store.name!r}: no such campaign under {store.root.parent}")
    runs = store.runs()
    wanted = set(manifest.get("keys", []))
    stored = runs[runs["key"].isin(wanted)] if len(runs) else runs
    counts = Counter(stored["status"]) if len(stored) else Counter()
    failures = stored[stored["status"] == "failed"] if len(stored) else stored
    return {
        "name": store.name,
        "design": manifest.get("design"),
        "n": len(wanted),
        "done": int(counts.get("ok", 0)),
        "failed": int(counts.get("failed", 0)),
        "pending": len(wanted) - len(stored),
        "model_version": manifest.get("model_version"),
        "failures": [
            {"design_index": int(r.design_index), "key": r.key, "reason": r.failure_reason} for r in failures.itertuples()
        ],
        "mean_wall_s": float(stored["wall_s"].mean()) if len(stored) else float("nan"),
    }


def load_table(store: ResultStore, ok_only: bool = True) -> pd.DataFrame:
    """The campaign's rows (one per run and load step), successful runs only by default."""
    t = store.table()
    return t[t["status"] == "ok"].reset_index(drop=True) if ok_only else t


def run_tracked(
    store: ResultStore,
    points: Sequence[tuple[PhantomParams, ModelConfig]],
    manifest: dict[str, Any],
    executor: Executor,
    params: dict[str, Any] | None,
    *,
    progress: bool = False,
) -> CampaignSummary:
    """``run_points`` as one MLflow run (``params`` logged; ``None``: no tracking); the executor is closed after.

    An interrupted campaign's run ends as KILLED, a finished one logs the result table."""
    from sampling.store import RESULTS

    tracker = None
    try:
        if params is not None:
            from sampling.tracking import CampaignTracker

            tracker = CampaignTracker(store.name, params)
        summary = run_points(store, points, manifest, executor, progress=progress, tracker=tracker)
    except BaseException:
        if tracker is not None:
            tracker.finish(None, None, status="KILLED")
        raise
    finally:
        executor.close()
    if tracker is not None:
        tracker.finish(summary, store.root / RESULTS)
    return summary
