"""File I/O shared by the stages: atomic writes (no half-written outputs) and JSON that names its file.

An interrupted run must never leave a truncated result behind, so every output is written to a temporary
file in the destination's directory and moved over the destination with ``os.replace`` (atomic on POSIX and
Windows within one file system).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating missing parent directories; return the path.

    Readers see either the old file or the complete new one, never a partial write. The file gets the
    permissions a plain ``open(path, "wb")`` would give it (``0o666`` less the umask).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    logger.debug("wrote %s (%d bytes)", path, len(data))
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see ``atomic_write_bytes``); return the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def read_json(path: str | os.PathLike[str]) -> Any:
    """Parse the JSON file at ``path``.

    Raises ``ValueError`` naming the file (and, for malformed JSON, the line and column) when the content is
    not valid UTF-8 JSON; ``OSError`` (e.g. ``FileNotFoundError``) when the file cannot be read.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    return value


def dumps_json(obj: Any, *, indent: int | None = None) -> str:
    """``json.dumps`` that emits strict JSON: NaN and infinities become ``null`` instead of bare ``NaN``."""
    return json.dumps(_finite_or_none(obj), indent=indent, allow_nan=False)

