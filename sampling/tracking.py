"""MLflow tracking of campaigns (and, later, trainings): the project's defaults in one place.

The tracking URI defaults to a SQLite file in the state home (``fem.paths``: ``$TARGETMOTION_HOME/mlflow.db``)
with artifacts under ``$TARGETMOTION_HOME/mlartifacts``; ``MLFLOW_TRACKING_URI`` overrides it, so a real
MLflow server works unchanged. Experiments are created before any worker starts (SQLite would otherwise report a locked
database).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` if set, else the SQLite store in the state home."""
    from fem.paths import home_path

    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{home_path('mlflow.db').resolve()}"


def artifacts_dir() -> Path:
    from fem.paths import home_path

    return home_path("mlartifacts").resolve()


def ensure_sqlite_store(path: Path) -> None:
    """Create MLflow's SQLite store at ``path`` whole or not at all: its schema (some forty migrations, seconds on a
    busy machine) is built in a file beside it, which is then linked into place only if no store has appeared
    meanwhile. A process killed while MLflow built the schema in place left a half-migrated database that every
    later call refused, so a campaign killed in its first seconds could not be resumed."""
    if path.exists():
        return
    from mlflow.tracking import MlflowClient

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        MlflowClient(tracking_uri=f"sqlite:///{tmp}").search_experiments()  # builds the schema
        try:
            os.link(tmp, path)  # atomic, and refuses to replace a store another process has just made
        except FileExistsError:
            pass
    finally:
        tmp.unlink(missing_ok=True)


def experiment(name: str) -> str:
    """Set the tracking URI and return the id of experiment ``name``, creating it (and a SQLite store) if needed."""
    import mlflow

    uri = tracking_uri()
    if uri.startswith("sqlite:///"):
        ensure_sqlite_store(Path(uri.removeprefix("sqlite:///")))
    mlflow.set_tracking_uri(uri)
    found = mlflow.get_experiment_by_name(name)
    if found is not None:
        return found.experiment_id
    location = None if "://" in uri and not uri.startswith("sqlite") else artifacts_dir().as_uri()
    return mlflow.create_experiment(name, artifact_location=location)


class CampaignTracker:
    """One MLflow run per campaign call: parameters up front, progress metrics, the table at the end."""

    def __init__(self, campaign: str, params: dict[str, Any], every: int = 10) -> None:
        import mlflow

        self._mlflow = mlflow
        exp = experiment("campaigns")
        self.run = mlflow.start_run(experiment_id=exp, run_name=campaign)
        mlflow.log_params({k: (str(v)[:500]) for k, v in params.items()})
        self.every = every

    def progress(self, summary: Any) -> None:
        if summary.ran % self.every == 0:
            self._log(summary)

    def _log(self, summary: Any) -> None:
        self._mlflow.log_metrics(
            {
                "runs_done": summary.already_done + summary.ran - summary.failed,
                "failures": summary.failed,
                "mean_wall_s": summary.mean_run_s if summary.run_wall_s else 0.0,
            },
            step=summary.ran,
        )

    def finish(self, summary: Any | None, table_path: Path | None, status: str = "FINISHED") -> None:
        if summary is not None:
            self._log(summary)
        if table_path is not None and table_path.exists():
            self._mlflow.log_artifact(str(table_path))
        self._mlflow.end_run(status=status)
