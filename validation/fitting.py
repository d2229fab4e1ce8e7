"""The pieces of a diagnosis's fit that need no FE run: the baseline's uncertain parameters refitted as a
linearised, penalised least-squares problem, and a candidate's predictions interpolated between the
parameter values that were run.

*Uncertain baseline parameters* (:class:`Nuisance`): a phantom is never known exactly: the skin's modulus
comes from elastography to a few per cent, its thickness and the target's depth from images to a tenth of a
millimetre, the freed part of a partial support to a per cent of the face. Each has a prior standard deviation. The
predictions' response to each is linearised (a finite difference of one prior sd, run once per phantom at
the baseline and shared by every candidate: the effects and these parameters act nearly independently), as
a relative change ``J`` per point, and refitted with the prior as a penalty::

    p(theta) = p (1 + J theta),   minimise  sum ((p(theta) - y) / u)^2 + sum (theta / s)^2

which is linear in ``theta``. Its effective number of parameters, ``trace`` of the hat matrix, is what the
lack-of-fit test and the AICc count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fem.params import PhantomParams


@dataclass(frozen=True)
class Nuisance:
    """One uncertain phantom parameter: its field, its prior sd (relative on a log scale when ``log``) and
    the support it exists for (``support_removed_fraction`` only with a partial support)."""

    field: str
    prior_sd: float
    log: bool = False
    support: str | None = None

    def applies(self, p: PhantomParams) -> bool:
        return self.support is None or p.support == self.support

    def shifted(self, p: PhantomParams, steps: float) -> PhantomParams:
        """``p`` with this parameter moved by ``steps`` prior sds."""
        value = getattr(p, self.field)
        new = value * math.exp(steps * self.prior_sd) if self.log else value + steps * self.prior_sd
        return p.replaced(**{self.field: float(new)})

    def label(self) -> str:
        return f"{self.field} (prior sd {self.prior_sd:g}{' relative' if self.log else ''})"


NUISANCE: tuple[Nuisance, ...] = (
    Nuisance("skin_modulus_mpa", 0.05, log=True),
    Nuisance("skin_thickness_mm", 0.05),
    Nuisance("target_depth_mm", 0.3),
    Nuisance("support_removed_fraction", 0.01, support="partial"),
)
"""The default uncertain baseline parameters and their prior sds (``diagnose(nuisance=...)``, ``()``: none)."""


@dataclass
class NuisanceFit:
    theta: np.ndarray
    """The fitted shifts in the parameters' own units (of the log for ``log``)."""
    predictions: np.ndarray
    chi2: float
    """``sum z^2`` of the data (the prior's penalty not included)."""
    penalty: float
    k_eff: float
    """Effective number of fitted parameters (trace of the hat matrix)."""


def fit_nuisance(p: np.ndarray, y: np.ndarray, u: np.ndarray, J: np.ndarray, prior_sd: np.ndarray,
                 mask: np.ndarray | None = None, W: np.ndarray | None = None) -> NuisanceFit:
    """The penalised linear fit of the module docstring on the points in ``mask`` (default all); the
    returned predictions cover every point (the left-out ones are predicted). ``W`` whitens the residuals in
    units of ``u`` where points are correlated (``chi2 = |W (p - y) / u|^2``): each row of ``W`` may mix only
    points that ``mask`` keeps or drops together."""
    mask = np.ones(len(y), bool) if mask is None else mask

    def white(v: np.ndarray) -> np.ndarray:
        return v if W is None else W @ v

    q = J.shape[1]
    if q == 0:
        e = white((p - y) / u)[mask]
        return NuisanceFit(np.zeros(0), p.copy(), float(e @ e), 0.0, 0.0)
    A = white((p[:, None] * J) / u[:, None])[mask]
    b = white((y - p) / u)[mask]
    H = A.T @ A + np.diag(1.0 / np.square(prior_sd))
    theta = np.linalg.solve(H, A.T @ b)
    pred = p * (1.0 + J @ theta)
    e = white((pred - y) / u)[mask]
    k_eff = float(np.trace(np.linalg.solve(H, A.T @ A)))
    return NuisanceFit(theta, pred, float(e @ e), float(np.sum(np.square(theta / prior_sd))), k_eff)


def leave_one_out(p: np.ndarray, y: np.ndarray, u: np.ndarray, J: np.ndarray, prior_sd: np.ndarray,
                  groups: np.ndarray, W: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For every group (condition) the objective on the others (data chi^2 + penalty) and the left-out
    group's predictions, the uncertain parameters refitted without it: ``(objective[g], predictions)``."""
    labels = list(dict.fromkeys(groups))
    objective = np.empty(len(labels))
    pred = np.empty_like(p)
    for i, g in enumerate(labels):
        out = groups == g
        fit = fit_nuisance(p, y, u, J, prior_sd, ~out, W)
        objective[i] = fit.chi2 + fit.penalty
        pred[out] = fit.predictions[out]
    return objective, pred


AXES = ("linear", "log", "ratio")
"""How a grid's parameter is interpolated: in itself, in its log (a parameter spanning decades), or in
``v / (1 + v)`` (a parameter from 0 to infinity whose infinite end is a point of the grid: the bonded
contact law is a Coulomb coefficient without limit)."""


def axis_maps(axis: bool | str) -> tuple[Any, Any]:
    """The forward and back maps of ``axis`` (one of ``AXES``; ``True``/``False``: log/linear)."""
    kind = {True: "log", False: "linear"}.get(axis, axis) if isinstance(axis, bool) else axis
    if kind == "linear":
        return (lambda v: v), (lambda t: t)
    if kind == "log":
        return np.log, np.exp
    if kind == "ratio":
        def fwd(v: Any) -> Any:
            v = np.asarray(v, float)
            with np.errstate(invalid="ignore"):
                out = np.where(np.isinf(v), 1.0, v / (1.0 + v))
            return out if out.ndim else float(out)

        def back(t: Any) -> Any:
            t = np.asarray(t, float)
            with np.errstate(divide="ignore", invalid="ignore"):
                out = np.where(t >= 1.0, np.inf, t / (1.0 - t))
            return out if out.ndim else float(out)
        return fwd, back
    raise ValueError(f"axis: got {axis!r}; allowed: {', '.join(AXES)}")


def interpolated(values: list[float], P: np.ndarray, log: bool | str, n: int = 121, scale: np.ndarray | None = None,
                 threshold: np.ndarray | None = None, span: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Predictions between the evaluated parameter ``values`` (rows of ``P``), shape-preserving (PCHIP) in
    the parameter (its log when ``log``): ``n`` values spanning them (or ``span``, inside their range), the
    evaluated ones there included.

    ``scale`` (one per point) reads point ``i`` at ``value / scale[i]``: a parameter that is a force,
    run on a mesh whose forces are ``1/scale`` of the reference's, acts on the reference at ``value``
    where it acted on the run at ``value / scale`` (clamped to the evaluated range).
    """
    from scipy.interpolate import PchipInterpolator

    values = np.asarray(values, float)
    if len(values) < 2:
        return values, P
    fwd, back = axis_maps(log)
    x = fwd(values)
    a, b = (x[0], x[-1]) if span is None else (max(fwd(span[0]), x[0]), min(fwd(span[1]), x[-1]))
    grid = np.union1d(np.linspace(a, b, n), x[(x >= a) & (x <= b)])
    read = fwd(back(grid)[:, None] / (np.ones(P.shape[1]) if scale is None else scale)[None, :])  # (n, points)
    if threshold is None:
        interp = PchipInterpolator(x, P, axis=0)
        return back(grid), np.stack([interp(np.clip(read[:, i], x[0], x[-1]))[:, i] for i in range(P.shape[1])], axis=1)
    dense = np.empty((grid.size, P.shape[1]))
    for i in range(P.shape[1]):
        t = fwd(threshold[i] / (1.0 if scale is None else scale[i]))  # the point's force, on the run's scale
        acts = x < t
        for side, on in ((acts, read[:, i] < t), (~acts, read[:, i] >= t)):
            xs = x[side]
            if xs.size == 0:  # no evaluated value on this side: the nearest one on the other
                xs, ps = x[~side], P[~side, i]
            else:
                ps = P[side, i]
            dense[on, i] = _extended(xs, ps, np.clip(read[on, i], x[0], x[-1]))
    return back(grid), dense


def _extended(xs: np.ndarray, ps: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """PCHIP through ``(xs, ps)`` inside their range, continued along the end segments' lines outside it."""
    from scipy.interpolate import PchipInterpolator

    if xs.size == 1:
        return np.full(xi.shape, ps[0])
    out = PchipInterpolator(xs, ps)(np.clip(xi, xs[0], xs[-1]))
    lo, hi = xi < xs[0], xi > xs[-1]
    out[lo] = ps[0] + (ps[1] - ps[0]) / (xs[1] - xs[0]) * (xi[lo] - xs[0])
    out[hi] = ps[-1] + (ps[-1] - ps[-2]) / (xs[-1] - xs[-2]) * (xi[hi] - xs[-1])
    return out


@dataclass(frozen=True)
class ProfileInterval:
    """A profile-likelihood interval: the parameter values whose profile objective lies within ``crit`` of its
    minimum, each end where the objective crosses that level (interpolated between the values run), or the
    grid's end when it never does there (``open_low`` / ``open_high``: the data do not bound it on that side
    within the grid)."""

    low: float
    high: float
    open_low: bool
    open_high: bool

    def union(self, other: ProfileInterval) -> ProfileInterval:
        low, high = min(self.low, other.low), max(self.high, other.high)
        open_low = any(iv.open_low for iv in (self, other) if iv.low == low)
        open_high = any(iv.open_high for iv in (self, other) if iv.high == high)
        return ProfileInterval(low, high, open_low, open_high)

    def covers(self, value: float) -> bool:
        """Whether ``value`` lies in it (beyond an open end counts: the data do not bound it there)."""
        return (self.open_low or self.low <= value) and (self.open_high or value <= self.high)

    def describe(self, fmt: Any = None) -> str:
        """The interval as text (``fmt``: how a value reads; default four significant figures)."""
        fmt = fmt or (lambda v: f"{v:.4g}")
        ends = [f"{'at or below ' if self.open_low else ''}{fmt(self.low)}", f"{fmt(self.high)}{' or above' if self.open_high else ''}"]
        return "-".join(ends) + (" (reaches the grid's end: the data do not bound it there)" if self.open_low or self.open_high else "")


def profile_interval(values: np.ndarray, objective: np.ndarray, crit: float, log: bool | str = False) -> ProfileInterval:
    """The interval of ``ProfileInterval`` from the profile ``objective`` at increasing parameter ``values``: from
    the outermost values within the level on either side (a second dip within it counts), each end interpolated
    linearly (in the log of the parameter when ``log``) towards the next value out, so that it is never narrower
    than the data allow because the values are discrete, and never of zero width while a value lies outside on
    either side. A non-finite objective (a failed run) counts as outside, and an end next to one is put at it (what
    lies between is unknown)."""
    x = np.asarray(values, float)
    o = np.asarray(objective, float)
    finite = np.isfinite(o)
    if not finite.any():
        raise ValueError("profile_interval: no finite objective")
    fwd, back = axis_maps(log)
    t = fwd(x)
    level = float(np.min(o[finite])) + crit
    inside = np.flatnonzero(finite & (o <= level))

    def end(j: int, k: int) -> tuple[float, bool]:
        if not 0 <= k < len(x):
            return float(x[j]), True
        if not finite[k]:
            return float(x[k]), False
        f = (level - o[j]) / (o[k] - o[j])  # o[k] > level >= o[j]
        return float(back(t[j] + f * (t[k] - t[j]))), False

    (low, open_low), (high, open_high) = end(int(inside[0]), int(inside[0]) - 1), end(int(inside[-1]), int(inside[-1]) + 1)
    return ProfileInterval(low, high, open_low, open_high)


def quadratic_interval(values: tuple[float, float, float], objective: tuple[float, float, float], crit: float,
                       log: bool | str = False) -> tuple[float, float] | None:
    """The ends where the parabola through three ``(value, objective)`` points (in the log of the value when
    ``log``) rises ``crit`` above its minimum; ``None`` when it does not open upwards or a value is not finite."""
    if not (np.isfinite(values).all() and np.isfinite(objective).all()):
        return None
    fwd, back = axis_maps(log)
    t = fwd(np.asarray(values, float))
    a, b, c = np.polyfit(t, np.asarray(objective, float), 2)
    if not a > 0:
        return None
    half = math.sqrt(crit / a)
    centre = -b / (2.0 * a)
    return float(back(centre - half)), float(back(centre + half))
