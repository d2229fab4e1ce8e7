"""One training as the CLI and active learning run it: campaigns in, a saved, evaluated, tracked model out."""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fem.io import atomic_write_text
from surrogate.dataset import Dataset, from_tables, split_runs
from surrogate.evaluate import evaluate, figures
from surrogate.model import METRICS
from surrogate.train import TrainConfig, split_seed, train

logger = logging.getLogger(__name__)


def load_tables(names: list[str], root: Path, required: bool = True) -> dict[str, pd.DataFrame]:
    """Campaign tables by name; a missing campaign is an error (``required``) or left out with a warning."""
    from sampling.campaign import load_table
    from sampling.store import ResultStore

    tables = {}
    for name in names:
        store = ResultStore(root / name)
        if store.manifest() is None:
            if required:
                raise ValueError(f"--campaign: no campaign {name!r} under {root}")
            logger.warning("campaign %s not found under %s; left out", name, root)
            continue
        tables[name] = load_table(store)
    if not tables:
        raise ValueError(f"--campaign: none of {', '.join(names)} exists under {root}")
    return tables


def training_split(model: Any, root: Path) -> tuple[dict[str, pd.DataFrame], Dataset, list[np.ndarray]]:
    """A saved model's training campaigns, its dataset and its split (training, validation, calibration row
    masks) as its training drew them: the same campaigns, fit-only ones and split seed."""
    names = list(model.meta["campaigns"])
    tables = load_tables(names, root)
    data = from_tables(list(tables.values()), names, features=model.features, fit_only=model.meta.get("fit_only_campaigns", ()))
    cfg = model.meta["train_config"]
    return tables, data, split_runs(data.run, cfg["split"], split_seed(cfg), data.fit_only)


def fit_only_of(names: list[str], root: Path, named: Sequence[str] = ()) -> list[str]:
    """A training's fit-only campaigns: those ``named`` and, among ``names``, every one whose points a model picked
    (design ``refine``), in that order, each once."""
    from sampling.store import ResultStore

    picked = [n for n in names if (ResultStore(root / n).manifest() or {}).get("design") == "refine"]
    if picked:
        logger.info("training: %s picked by a model (refine): fit-only", ", ".join(picked))
    return list(dict.fromkeys([*named, *picked]))


def train_evaluate_log(train_tables: Mapping[str, pd.DataFrame], test_tables: Mapping[str, pd.DataFrame], cfg: TrainConfig,
                       out: Path, mlflow: bool = True, promote: bool = True, tags: Mapping[str, str] | None = None,
                       fit_only: Sequence[str] = (), progress: bool = False) -> dict[str, Any]:
    """Train on ``train_tables`` (those named in ``fit_only`` only fitted: ``surrogate.train``), save under
    ``out/model``, evaluate on ``test_tables`` (metrics and figures under ``out``) and, with ``mlflow``, log and
    register the run (champion only if ``promote`` and it is better). The MLflow run starts before the training,
    so its losses appear as it goes; ``progress`` shows a bar over the epochs."""
    from sampling.progress import progress_bar

    overlap = set(train_tables) & set(test_tables)
    if overlap:
        raise ValueError(f"--test-campaign: {', '.join(sorted(overlap))} is also a training campaign")
    data = from_tables(list(train_tables.values()), list(train_tables), fit_only=fit_only)
    run_id, log_epoch = None, None
    if mlflow:
        from surrogate.registry import start_training_run

        run_id, log_epoch = start_training_run(tags)
    bar = progress_bar(cfg.max_epochs, enabled=progress, desc="training", unit="epoch")

    def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
        bar.update()
        bar.set_postfix(val_loss=f"{val_loss:.3g}")
        if log_epoch is not None:
            log_epoch(epoch, train_loss, val_loss)

    try:
        model, history = train(data, cfg, on_epoch=on_epoch)
    except BaseException:
        if run_id is not None:
            from surrogate.registry import end_training_run

            end_training_run(run_id, "FAILED")
        raise
    finally:
        bar.close()
        if log_epoch is not None:
            log_epoch.flush()
    out = Path(out)
    model.save(out / "model")
    metrics, pred = evaluate(model, test_tables)
    figs = figures(pred, out / "figures")
    atomic_write_text(out / "test_metrics.json", json.dumps(metrics, indent=1))
    # A copy travels with the model (the registry's artifact, the planner's /v1/model).
    atomic_write_text(out / "model" / METRICS, json.dumps({k: metrics[k] for k in ("overall", "per_case")}, indent=1))
    info: dict[str, Any] = {}
    if mlflow:
        from surrogate.registry import log_training, registered_champion

        champion = registered_champion() if promote else None
        # The champion is judged on the same test campaigns as the new model.
        current = None if champion is None else evaluate(champion, test_tables)[0]["overall"]["p95_rel_error"]
        info = log_training(model, out / "model", history, metrics, figs, cfg.seed, promote=promote, champion_score=current,
                            tags=tags, run_id=run_id)
    return {"model": model, "model_dir": out / "model", "history": history, "metrics": metrics, "n_runs": data.n_runs,
            "campaigns": list(train_tables), "mlflow": info}
