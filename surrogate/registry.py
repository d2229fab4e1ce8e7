"""Training runs in MLflow and the model registry: ``target-motion`` with the alias ``champion``.

A training is one MLflow run: parameters (architecture, data hash, campaigns, seed), per-epoch losses,
test metrics, the evaluation figures, and the model (pyfunc from code, with a signature and an input
example). The new version becomes ``champion`` only if it beats the current champion on the test set
(the overall 95th-percentile relative error of target motion). ``load`` reads the shipped champion, the
registry's champion, or any saved model directory, without unpickling anything.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from collections.abc import Mapping
from typing import Any

from sampling.tracking import experiment, tracking_uri
from surrogate.model import Surrogate

logger = logging.getLogger(__name__)

REGISTERED = "target-motion"
ALIAS = "champion"
SHIPPED = "champion"
"""``--model champion``: the champion shipped inside the package (no MLflow needed, so plans start fast)."""
REGISTRY = "registry"
"""``--model registry``: the tracking store's ``target-motion@champion`` (what ``train`` last promoted)."""
MODEL_CHOICES = f"'{SHIPPED}' (shipped with the toolkit), '{REGISTRY}' (the MLflow registry's champion) or a model directory"


def shipped_champion_dir() -> Path:
    """Where the champion that ships with the toolkit lives (inside the installed ``surrogate`` package)."""
    from fem.paths import package_data

    return package_data("surrogate", "champion")
SCORE = "test_p95_rel_error"


class EpochLogger:
    """Logs the epoch losses of a running training to its MLflow run, in batches of ``every`` epochs."""

    def __init__(self, run_id: str, every: int = 25) -> None:
        from mlflow.tracking import MlflowClient

        self.run_id, self.every, self._client, self._pending = run_id, every, MlflowClient(), []

    def __call__(self, epoch: int, train_loss: float, val_loss: float) -> None:
        import time

        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self._pending += [Metric("train_loss", float(train_loss), now, epoch), Metric("val_loss", float(val_loss), now, epoch)]
        if len(self._pending) >= 2 * self.every:
            self.flush()

    def flush(self) -> None:
        if self._pending:
            self._client.log_batch(self.run_id, metrics=self._pending)
            self._pending = []


def start_training_run(tags: Mapping[str, str] | None = None) -> tuple[str, EpochLogger]:
    """Open the MLflow run of a training before it starts (closed by ``log_training``), and its epoch logger."""
    from mlflow.tracking import MlflowClient

    exp = experiment("surrogate")
    run = MlflowClient().create_run(exp, run_name=(tags or {}).get("purpose", "train"), tags=dict(tags or {}))
    return run.info.run_id, EpochLogger(run.info.run_id)


def end_training_run(run_id: str, status: str) -> None:
    from mlflow.tracking import MlflowClient

    MlflowClient().set_terminated(run_id, status)


def log_training(model: Surrogate, model_dir: Path, history: dict, test_metrics: dict, figures: dict[str, Path],
                 seed: int, promote: bool = True, champion_score: float | None = None,
                 tags: Mapping[str, str] | None = None, run_id: str | None = None) -> dict[str, Any]:
    """Log one training run, register its model, and move the champion alias if it is better.

    ``champion_score`` is the current champion's score on the same test campaigns (``None``: no champion);
    the new version is promoted only if it scores lower. ``run_id``: the run ``start_training_run`` opened, whose
    epoch losses are already logged; without it a new run is made and the losses are logged here."""
    import mlflow
    from mlflow.models import infer_signature
    from mlflow.tracking import MlflowClient

    from surrogate import mlflow_model
    from surrogate.train import split_seed

    exp = experiment("surrogate")
    net = model.meta.get("train_config", {})
    started = (mlflow.start_run(run_id=run_id) if run_id is not None
               else mlflow.start_run(experiment_id=exp, run_name=(tags or {}).get("purpose", "train"), tags=dict(tags or {})))
    with started as run:
        mlflow.log_params({
            "members": net.get("members"), "width": net.get("width"), "depth": net.get("depth"), "lr": net.get("lr"),
            "batch": net.get("batch"), "seed": seed, "data_hash": model.meta["data_hash"],
            "campaigns": ",".join(model.meta["campaigns"]), "features": ",".join(model.features),
            "fit_only_campaigns": ",".join(model.meta.get("fit_only_campaigns", [])),
            "split_seed": split_seed(net) if net else seed, "epochs": history["epochs"],
            "bootstrap": bool(net.get("bootstrap", False)),
        })
        from mlflow.entities import Metric
        import time as _t

        now = int(_t.time() * 1000)
        batch = [] if run_id is not None else [Metric(k, float(v), now, i) for k in ("train_loss", "val_loss")
                                               for i, v in enumerate(history[k])]
        client = MlflowClient()
        for start in range(0, len(batch), 900):
            client.log_batch(run.info.run_id, metrics=batch[start : start + 900])
        flat = {f"test_{k}": v for k, v in test_metrics["overall"].items()}
        for case, m in test_metrics["per_case"].items():
            flat.update({f"test_{case}_{k}": v for k, v in m.items()})
        mlflow.log_metrics({k: float(v) for k, v in flat.items()})
        for path in figures.values():
            mlflow.log_artifact(str(path), artifact_path="figures")
        example = mlflow_model.example_input()
        out = mlflow_model.SurrogatePyfunc()
        out.model = model
        signature = infer_signature(example, out.predict(None, example))
        info = mlflow.pyfunc.log_model(
            name="model",
            python_model=str(Path(mlflow_model.__file__)),
            artifacts={"surrogate": str(model_dir)},
            signature=signature,
            input_example=example,
        )
        version = mlflow.register_model(info.model_uri, REGISTERED).version
    client = MlflowClient()
    score = flat[SCORE]
    current = champion_score
    promoted = promote and (current is None or score < current)
    if promoted:
        client.set_registered_model_alias(REGISTERED, ALIAS, version)
    logger.info("registered %s version %s (%s %.4g; champion's %s): %s", REGISTERED, version, SCORE, score,
                "none" if current is None else f"{current:.4g}", "now champion" if promoted else "not promoted")
    return {"run_id": run.info.run_id, "version": version, "promoted": promoted, "score": score, "champion_score": current}


def registered_champion() -> Surrogate | None:
    """The registry's champion, or ``None`` if the registry has none (no fallback to the committed copy)."""
    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(tracking_uri())
    try:
        MlflowClient().get_model_version_by_alias(REGISTERED, ALIAS)
    except Exception:  # noqa: BLE001 - no registered model or no alias yet
        return None
    with tempfile.TemporaryDirectory() as tmp:
        local = mlflow.artifacts.download_artifacts(f"models:/{REGISTERED}@{ALIAS}", dst_path=tmp)
        found = next(Path(local).rglob("surrogate.json"), None)
        return Surrogate.load(found.parent) if found is not None else None


def load(model: str = SHIPPED) -> Surrogate:
    """``champion`` (the copy shipped with the package), ``registry`` (the MLflow registry's champion alias)
    or the path of a saved model directory."""
    if model == SHIPPED:
        return Surrogate.load(shipped_champion_dir())
    if model == REGISTRY:
        found = registered_champion()
        if found is None:
            raise ValueError(f"--model registry: the tracking store {tracking_uri()} has no {REGISTERED}@{ALIAS}; "
                             f"train one (targetmotion train) or use --model {SHIPPED}")
        logger.info("loaded the champion %s@%s from %s", REGISTERED, ALIAS, tracking_uri())
        return found
    if not Path(model).exists():
        raise ValueError(f"--model {model}: no such model directory; allowed: {MODEL_CHOICES}")
    return Surrogate.load(model)
