"""One progress-bar helper for long work (campaigns, training, diagnosis): tqdm on stderr when enabled and
stderr is a terminal, a silent stand-in otherwise; ``targetmotion -q`` silences every bar (``QUIET``)."""

from __future__ import annotations

import sys
from typing import Any

QUIET = False
"""Set by the CLI's ``-q``: no bar anywhere, whatever a caller asks for."""


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, *, enabled: bool = False, desc: str = "", unit: str = "run") -> Any:
    """A bar with rate and ETA (tqdm) if ``enabled``, not ``QUIET`` and stderr is a terminal, else a no-op object
    (a log file or a pipe gets no carriage-return noise)."""
    if not enabled or QUIET or not sys.stderr.isatty():
        return _Silent()
    try:
        from tqdm import tqdm
    except ImportError:
        return _Silent()
    return tqdm(total=total, desc=desc, file=sys.stderr, unit=unit, dynamic_ncols=True, smoothing=0.1)
