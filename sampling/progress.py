"""One progress-bar helper for long work: tqdm on stderr when enabled, a silent stand-in otherwise."""

from __future__ import annotations

import sys
from typing import Any


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, *, enabled: bool = False, desc: str = "") -> Any:
    """A bar with rate and ETA (tqdm) if ``enabled`` and tqdm is installed, else a no-op object."""
    if not enabled:
        return _Silent()
    try:
        from tqdm import tqdm
    except ImportError:
        return _Silent()
    return tqdm(total=total, desc=desc, file=sys.stderr, unit="run", dynamic_ncols=True, smoothing=0.1)
