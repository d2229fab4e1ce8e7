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


def umask() -> int:
    """The process's umask (read by setting it and putting it back: the only portable way)."""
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
        os.chmod(tmp, 0o666 & ~umask())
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
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deeply to be a record") from None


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



MAX_ARRAY_BYTES = 2 * 1024**3
"""Largest array a reader accepts from a file (2 GiB): a header may claim any shape, and numpy would try to
allocate it before reading a byte of data."""


def _checked_header(fh: Any, name: str, max_bytes: int) -> int:
    """Read and check an .npy header from ``fh`` (left at the start of the data): numbers only, a size that fits;
    the array's size in bytes."""
    import numpy as np

    fmt = np.lib.format
    start = fh.read(6)
    if not start:
        raise ValueError(f"{name}: empty file; expected a NumPy array")
    if start != b"\x93NUMPY":
        raise ValueError(f"{name}: not a NumPy .npy array (no NumPy magic string at the start)")
    major = fh.read(2)[:1]
    try:
        shape, _, dtype = (fmt.read_array_header_1_0 if major == b"\x01" else fmt.read_array_header_2_0)(fh)
    except (ValueError, SyntaxError, EOFError) as exc:
        raise ValueError(f"{name}: a damaged .npy header ({exc})") from None
    if dtype.hasobject:
        raise ValueError(f"{name}: holds Python objects; only arrays of numbers are read")
    size = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if size > max_bytes:
        raise ValueError(f"{name}: its header claims an array of shape {shape} ({_bytes(size)}); "
                         f"at most {_bytes(max_bytes)} is read")
    return size


def _bytes(n: int) -> str:
    return f"{n / 1024**3:.1f} GiB" if n >= 1024**3 else f"{n / 1024**2:.2f} MiB"


def load_arrays(path: str | os.PathLike[str], max_bytes: int = MAX_ARRAY_BYTES, data: bytes | None = None) -> dict[str, Any]:
    """The arrays of an ``.npy`` (under ``"array"``) or ``.npz`` file, read without pickles, each header checked
    first (``MAX_ARRAY_BYTES``); every failure is a ``ValueError`` naming the file and what is wrong with it.
    With ``data`` the file's bytes are read from memory (an upload) and ``path`` only names it and its format."""
    import io
    import zipfile
    import zlib

    import numpy as np

    path = Path(path)

    def opened() -> Any:
        return io.BytesIO(data) if data is not None else open(path, "rb")

    try:
        if path.suffix.lower() == ".npz":
            if (len(data) if data is not None else path.stat().st_size) == 0:
                raise ValueError(f"{path}: empty file; expected a NumPy .npz archive")
            try:
                zf = zipfile.ZipFile(opened())
            except zipfile.BadZipFile:
                raise ValueError(f"{path}: not a NumPy .npz archive (not a zip file)") from None
            out = {}
            total = 0
            with zf:
                for info in zf.infolist():
                    if not info.filename.endswith(".npy"):
                        continue
                    key = info.filename[:-4]
                    try:
                        with zf.open(info) as fh:
                            total += _checked_header(fh, f"{path}: {key}", max_bytes - total)
                        with zf.open(info) as fh:
                            out[key] = np.lib.format.read_array(fh, allow_pickle=False)
                    except zipfile.BadZipFile as exc:
                        raise ValueError(f"{path}: {key}: damaged ({exc})") from None
            if not out:
                raise ValueError(f"{path}: holds no arrays")
            return out
        with opened() as fh:
            _checked_header(fh, str(path), max_bytes)
            fh.seek(0)
            return {"array": np.lib.format.read_array(fh, allow_pickle=False)}
    except ValueError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot be read as a NumPy array ({exc})") from None
    except EOFError:
        raise ValueError(f"{path}: truncated (the data ends before the array does)") from None
    except (zlib.error, RuntimeError, NotImplementedError, OverflowError, TypeError, OSError) as exc:
        # a damaged or encrypted archive member, an unsupported compression, a header whose shape overflows
        raise ValueError(f"{path}: cannot be read as a NumPy array ({type(exc).__name__}: {exc})") from None
