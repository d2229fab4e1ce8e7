"""The result store of a campaign: Parquet under ``runs/campaigns/NAME/``, keyed by a hash of the inputs.

Layout::

    manifest.json        the campaign's design, space and model configuration (written once)
    results.parquet      compacted results, one row per (run, load step); a failed run has one row, step -1
    parts/KEY.parquet    results written since the last compaction, one file per run

Every write is atomic (a temporary file renamed into place), and only the campaign's driver process
writes, so a campaign killed at any point leaves whole files only. A run's key hashes its parameters, its
model configuration and the FE model's version: a rerun skips every key already stored, and reading
drops any duplicate a kill between compaction and cleanup may have left, so nothing is recorded twice.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pandas as pd
from pyarrow import ArrowException

from fem.io import atomic_write_text, read_json, umask
from fem.params import ModelConfig, PhantomParams
from fem.result import FEResult, model_version_of

logger = logging.getLogger(__name__)

RESULTS = "results.parquet"
PARTS = "parts"
MANIFEST = "manifest.json"
PARAM_FIELDS = tuple(PhantomParams.__dataclass_fields__)
STEP_COLUMNS = (
    "step",
    "indentation_mm",
    "force_n",
    "target_motion_mm",
    "target_motion_3d_mm",
    "target_u_mm",
    "target_v_mm",
    "target_w_mm",
    "centroid_motion_mm",
    "centroid_u_mm",
    "centroid_v_mm",
    "centroid_w_mm",
    "contact_nodes",
    "contact_area_mm2",
)


KEYLESS_DEFAULTS = {"entry_mm": 0.0}
"""Fields added to ``PhantomParams`` after runs were stored: at their default they stay out of the key, so a
stored run keeps its key (and a campaign resumes rather than running everything again)."""


def run_key(params: PhantomParams, config: ModelConfig, model_version: str | None = None) -> str:
    """Hash of a run's inputs, the model version and any plug-in effect's name and version (hex, 20
    characters; without plug-ins the key is what it always was, so stored campaigns resume)."""
    version = model_version_of(params) if model_version is None else model_version
    pdoc = {k: v for k, v in params.to_dict().items() if not (k in KEYLESS_DEFAULTS and v == KEYLESS_DEFAULTS[k])}
    doc = {"params": pdoc, "config": config.to_dict(), "model_version": version}
    if config.effects:  # a plug-in's runs are its version's: a new release of it is a new run
        from fem.effects import plugin_versions

        plugins = plugin_versions(config)
        if plugins:
            doc["plugins"] = plugins
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:20]


def _common(key: str, index: int, params: PhantomParams, config: ModelConfig) -> dict[str, Any]:
    row: dict[str, Any] = {"key": key, "design_index": int(index)}
    row.update({f: getattr(params, f) for f in PARAM_FIELDS})
    row["friction"] = str(config.friction)
    row["config_json"] = config.to_json(sort_keys=True)
    return row


def result_rows(key: str, index: int, result: FEResult) -> pd.DataFrame:
    """One row per load step of a successful run."""
    common = _common(key, index, result.params, result.config)
    common.update(
        status=result.status,
        failure_reason=result.failure_reason,
        model_version=result.model_version,
        dofs=result.dofs,
        wall_s=result.wall_s,
    )
    rows = []
    for k, s in enumerate(result.steps, 1):
        u, v, w = s.target_displacement_mm
        cu, cv, cw = s.centroid_displacement_mm
        rows.append(
            common
            | {
                "step": k,
                "indentation_mm": s.indentation_mm,
                "force_n": s.force_n,
                "target_motion_mm": s.target_motion_mm,
                "target_motion_3d_mm": s.target_motion_3d_mm,
                "target_u_mm": u,
                "target_v_mm": v,
                "target_w_mm": w,
                "centroid_motion_mm": s.centroid_motion_mm,
                "centroid_u_mm": cu,
                "centroid_v_mm": cv,
                "centroid_w_mm": cw,
                "contact_nodes": s.contact_nodes,
                "contact_area_mm2": s.contact_area_mm2,
            }
        )
    return pd.DataFrame(rows)


def failure_rows(key: str, index: int, params: PhantomParams, config: ModelConfig, reason: str, wall_s: float) -> pd.DataFrame:
    """The single row of a failed run: its inputs and the reason."""
    row = _common(key, index, params, config)
    row.update(status="failed", failure_reason=reason, model_version=model_version_of(params), dofs=0, wall_s=wall_s)
    row.update({c: float("nan") for c in STEP_COLUMNS})
    row["step"] = -1
    return pd.DataFrame([row])


LOCK = ".writer.lock"
QUARANTINE = "damaged"


class StoreError(ValueError):
    """A store file that cannot be read: the message names it and how to recover."""


class StoreBusy(ValueError):
    """Another process holds the store's writer lock."""


def _atomic_parquet(df: pd.DataFrame, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        df.to_parquet(tmp, index=False)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600; a store is shared like any file the user writes
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _comparable(value: Any) -> Any:
    """A manifest entry with the phantom fields of ``KEYLESS_DEFAULTS`` left out at their defaults (a campaign
    stored before such a field existed is the same campaign)."""
    if isinstance(value, Mapping):
        return {k: _comparable(v) for k, v in value.items()
                if not (k in KEYLESS_DEFAULTS and v == KEYLESS_DEFAULTS[k])}
    if isinstance(value, list):
        return [_comparable(v) for v in value]
    return value


class ResultStore:
    """The Parquet store of one campaign directory.

    One writer at a time: ``writer()`` holds an exclusive file lock (released by the system if the process
    dies) while a campaign runs, writes its manifest and compacts. Readers take no lock: every file is
    replaced atomically, and a part file that a compaction removes while it is read is found in the table."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    @property
    def name(self) -> str:
        return self.root.name

    @contextlib.contextmanager
    def writer(self, wait: bool = False) -> Iterator[None]:
        """Hold the store's writer lock; a second writer waits (``wait``) or is refused (``StoreBusy``)."""
        from filelock import FileLock, Timeout

        self.root.mkdir(parents=True, exist_ok=True)
        lock = FileLock(self.root / LOCK, timeout=-1 if wait else 0)
        try:
            lock.acquire()
        except Timeout:
            holder = (self.root / f"{LOCK}.pid").read_text().strip() if (self.root / f"{LOCK}.pid").exists() else "?"
            raise StoreBusy(f"campaign {self.name!r} ({self.root}) is being written by another process (pid {holder}); "
                            "wait for it to finish, or choose another --name") from None
        try:
            atomic_write_text(self.root / f"{LOCK}.pid", f"{os.getpid()}\n")
            yield
        finally:
            lock.release()

    # --- manifest -----------------------------------------------------------------------------------
    def manifest(self) -> dict[str, Any] | None:
        path = self.root / MANIFEST
        if not path.exists():
            return None
        try:
            doc = read_json(path)
        except (ValueError, OSError) as exc:
            raise StoreError(f"{exc}; the campaign's manifest is damaged: remove {path} and run the campaign again "
                             "with the same design and seed (its stored runs are kept)") from None
        if not isinstance(doc, dict):
            raise StoreError(f"{path}: holds {type(doc).__name__}; expected the campaign's manifest (a JSON object)")
        return doc

    def ensure_manifest(self, manifest: Mapping[str, Any]) -> None:
        """Write the manifest of a new campaign, or check that a resumed one is the same campaign (under
        ``writer()``, so the check and the write cannot interleave with another process's)."""
        existing = self.manifest()
        if existing is None:
            atomic_write_text(self.root / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))
            return
        for field in ("design", "n", "seed", "space", "config"):
            if _comparable(existing.get(field)) != _comparable(manifest.get(field)):
                raise ValueError(
                    f"campaign {self.name!r} exists with a different {field} "
                    f"({existing.get(field)!r} there, {manifest.get(field)!r} asked); choose another --name"
                )

    # --- results ------------------------------------------------------------------------------------
    def record(self, rows: pd.DataFrame) -> None:
        """Store one run's rows (atomically, one part file)."""
        keys = rows["key"].unique()
        if len(keys) != 1:
            raise ValueError(f"record: expected the rows of one run, got keys {list(keys)}")
        _atomic_parquet(rows, self.root / PARTS / f"{keys[0]}.parquet")

    def _parts(self) -> list[Path]:
        d = self.root / PARTS
        return sorted(d.glob("*.parquet")) if d.exists() else []

    def _read(self, path: Path, **kwargs: Any) -> pd.DataFrame:
        """One Parquet file of the store; a damaged one is a ``StoreError`` naming it and the repair."""
        if path.is_dir():
            raise StoreError(f"{path}: is a directory, not a Parquet file; {self._repair_hint()}")
        try:
            df = pd.read_parquet(path, **kwargs)
        except FileNotFoundError:
            raise
        except (OSError, ValueError, ArrowException) as exc:
            raise StoreError(f"{path}: unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:200]}); "
                             f"{self._repair_hint()}") from None
        if "key" not in df.columns and "columns" not in kwargs:
            raise StoreError(f"{path}: not a result table of this toolkit (no 'key' column); {self._repair_hint()}")
        return df

    def _repair_hint(self) -> str:
        return (f"run 'targetmotion campaign repair {self.name} --root {self.root.parent}' to set the damaged files "
                f"aside (in {self.root / QUARANTINE}) and run their points again")

    def _read_parts(self, listed: list[Path]) -> tuple[list[pd.DataFrame], bool]:
        """The ``listed`` part files' tables, and whether one vanished meanwhile (a compaction moved it into the table)."""
        frames, vanished = [], False
        for p in listed:
            try:
                frames.append(self._read(p))
            except FileNotFoundError:
                vanished = True
        return frames, vanished

    def table(self) -> pd.DataFrame:
        """Every stored row, one copy per run key."""
        for _ in range(3):  # a compaction that ran while we read: read again
            listed = self._parts()  # listed before the table is read: a part compacted meanwhile then vanishes
            frames = [self._read(self.root / RESULTS)] if (self.root / RESULTS).exists() else []
            parts, vanished = self._read_parts(listed)
            if not vanished:
                break
        frames.extend(parts)
        if not frames:
            return pd.DataFrame(columns=["key", "design_index", "status", "step"])
        df = pd.concat(frames, ignore_index=True)
        for name, default in KEYLESS_DEFAULTS.items():  # rows stored before the field existed
            df[name] = df[name].fillna(default) if name in df else default
        # A key stored twice (killed between compaction and cleanup) has identical rows: keep one copy.
        return df.drop_duplicates(subset=["key", "step"], keep="first").reset_index(drop=True)

    def run_rows(self, key: str) -> pd.DataFrame:
        """The stored rows of one run (its part file, else its rows in the compacted table); empty if none."""
        part = self.root / PARTS / f"{key}.parquet"
        try:
            if part.exists():
                return self._read(part)
        except FileNotFoundError:
            pass  # compacted meanwhile
        if (self.root / RESULTS).exists():
            return self._read(self.root / RESULTS, filters=[("key", "==", key)])
        return pd.DataFrame(columns=["key", "step", "status"])

    def done_keys(self) -> set[str]:
        parts = {p.stem for p in self._parts()}  # listed first: a part compacted meanwhile is in the table
        keys: set[str] = set(parts)
        if (self.root / RESULTS).exists():
            keys.update(self._read(self.root / RESULTS, columns=["key"])["key"])
        return keys

    def check(self) -> list[tuple[Path, str]]:
        """The store's unreadable files, each with what is wrong with it (empty: the store is sound)."""
        bad = []
        for path in ([self.root / RESULTS] if (self.root / RESULTS).exists() else []) + self._parts():
            try:
                self._read(path)
            except StoreError as exc:
                bad.append((path, str(exc).split("; run ", 1)[0]))
            except FileNotFoundError:
                continue
        return bad

    def repair(self) -> list[Path]:
        """Move every unreadable file into ``damaged/`` (nothing is deleted); their runs are then pending and
        run again by the next ``campaign run``. Holds the writer lock. Returns the files moved."""
        import time

        moved = []
        with self.writer():
            for path, _ in self.check():
                stamp = time.strftime("%Y%m%dT%H%M%S")
                name = path.name if path.parent == self.root else f"{PARTS}-{path.name}"
                target = self.root / QUARANTINE / f"{stamp}-{name}"
                k = 1
                while target.exists():  # an earlier repair's file is never overwritten
                    target, k = self.root / QUARANTINE / f"{stamp}-{k}-{name}", k + 1
                target.parent.mkdir(exist_ok=True)
                os.replace(path, target)
                moved.append(target)
        return moved

    def compact(self) -> int:
        """Merge the part files into ``results.parquet`` (atomically), then remove them; return how many."""
        parts = self._parts()
        if not parts:
            return 0
        table = self.table()
        _atomic_parquet(table.sort_values(["design_index", "step"], kind="stable"), self.root / RESULTS)
        for p in parts:
            p.unlink(missing_ok=True)
        return len(parts)

    def runs(self) -> pd.DataFrame:
        """One row per run: key, design index, status, failure reason, wall time."""
        t = self.table()
        cols = [c for c in ("key", "design_index", "status", "failure_reason", "wall_s", "dofs") if c in t]
        return t.drop_duplicates("key")[cols].sort_values("design_index").reset_index(drop=True)
