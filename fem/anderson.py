"""Anderson acceleration of a fixed-point iteration ``x <- G(x)``.

A modified Newton method (a tangent kept over several iterations and load steps) is such an iteration: it
converges linearly, at a rate set by how far the kept tangent has drifted from the true one. When the drift
is confined to a few modes (here: the elements beside the indentor's rim, where the strain concentrates),
Anderson's extrapolation over the last ``depth`` iterates removes those modes in about as many iterations,
without a new factorisation (Walker & Ni, SIAM J. Numer. Anal. 49, 2011: "type II", least squares on the
differences of the fixed-point residuals). The differences depend on the map's Jacobian only, so they stay
valid when the map changes by a constant (``new_step``: the next load step on the same tangent), and the next
step's first iterate is already extrapolated.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class Anderson:
    """Type-II Anderson mixing of depth ``depth`` (``depth=0``: the plain iteration)."""

    def __init__(self, depth: int) -> None:
        if depth < 0:
            raise ValueError(f"depth: got {depth!r}; allowed: an integer >= 0")
        self.depth = depth
        self.reset()

    def reset(self) -> None:
        """Forget the history (after the map changed, e.g. a new tangent)."""
        self._x: np.ndarray | None = None
        self._g: np.ndarray | None = None
        self._dx: deque[np.ndarray] = deque(maxlen=self.depth)
        self._dg: deque[np.ndarray] = deque(maxlen=self.depth)

    def new_step(self) -> None:
        """The map changed by a constant (a kept tangent's iteration at the next load): keep the differences,
        which carry its Jacobian, but pair no iterate of the old map with one of the new."""
        self._x = None
        self._g = None

    def __call__(self, x: np.ndarray, gx: np.ndarray) -> np.ndarray:
        """The next iterate from the current one ``x`` and its image ``gx = G(x)``."""
        g = gx - x
        if self.depth == 0:
            return gx
        if self._x is not None:
            self._dx.append(x - self._x)
            self._dg.append(g - self._g)
        self._x, self._g = x, g
        if not self._dg:
            return gx
        dG = np.column_stack(self._dg)
        gamma = np.linalg.lstsq(dG, g, rcond=1e-12)[0]
        return gx - (np.column_stack(self._dx) + dG) @ gamma
