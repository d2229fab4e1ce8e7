"""Sobol sensitivity indices from a Saltelli design and its outputs (SALib ``analyze.sobol``), and the
Ishigami function with its analytic indices, which checks the whole space -> design -> analysis path.

>>> import numpy as np
>>> from sampling.designs import make_design
>>> from sampling.space import Dimension, ParameterSpace
>>> space = ParameterSpace((Dimension("skin_thickness_mm", 1, 2), Dimension("target_depth_mm", 15, 25),
...                         Dimension("poisson_ratio", 0.1, 0.4)))
>>> design = make_design("saltelli", space, 2**10, seed=3)
>>> si = sobol_indices(design, ishigami(design.unit * 2 * np.pi - np.pi), seed=3)
>>> si["ST"].idxmax()
'skin_thickness_mm'
"""

from __future__ import annotations

import logging
import math
import types
from collections.abc import Mapping

import numpy as np
import pandas as pd

from sampling.designs import Design

logger = logging.getLogger(__name__)

COLUMNS = ("S1", "S1_conf", "ST", "ST_conf")


def sobol_indices(
    design: Design,
    y: np.ndarray,
    second_order: bool | None = None,
    n_resamples: int = 1000,
    conf_level: float = 0.95,
    seed: int | None = None,
) -> pd.DataFrame:
    """First-order and total Sobol indices of ``y`` over a Saltelli design, with bootstrap intervals.

    Parameters
    ----------
    design
        A ``saltelli`` design (``make_design("saltelli", ...)``).
    y
        One output per design row, ``(design.n,)``, computed on ``design.values``.
    second_order
        Whether to compute second-order indices; ``None`` takes the design's own setting, and a value that
        disagrees with how the design was sampled is an error.
    n_resamples, conf_level
        Bootstrap resamples and confidence level of the intervals.
    seed
        Seed of the bootstrap (reproducible intervals).

    Returns
    -------
    pandas.DataFrame
        Indexed by dimension name, columns ``S1, S1_conf, ST, ST_conf``; the ``*_conf`` columns are
        half-widths of the intervals as SALib gives them (z times the bootstrap standard deviation).
        ``attrs`` holds ``N``, ``conf_level``, ``second_order`` and, with second order, ``S2`` and
        ``S2_conf`` as square DataFrames (upper triangle filled).

    References
    ----------
    Saltelli et al. (2010), doi:10.1016/j.cpc.2009.09.018; Sobol' (2001), doi:10.1016/S0378-4754(00)00270-6.
    """
    from SALib.analyze import sobol as salib_sobol

    if not isinstance(design, Design):
        raise TypeError(f"sobol_indices design: got {type(design).__name__}; expected a Design")
    if design.name != "saltelli":
        raise ValueError(
            f"sobol_indices design: got a {design.name!r} design; Sobol indices need a 'saltelli' design "
            "(make_design('saltelli', space, N, seed))"
        )
    sampled = bool(design.options.get("second_order", False))
    if second_order is None:
        second_order = sampled
    elif bool(second_order) != sampled:
        raise ValueError(
            f"sobol_indices second_order: got {second_order!r}, but the design was sampled with "
            f"second_order={sampled}; the row layout differs"
        )
    y = np.asarray(y, dtype=float)
    if y.ndim == 2 and y.shape[1] == 1:
        y = y[:, 0]
    if y.ndim != 1 or y.shape[0] != design.n:
        raise ValueError(f"sobol_indices y: got shape {y.shape}; expected ({design.n},), one value per design row")
    bad = int((~np.isfinite(y)).sum())
    if bad:
        raise ValueError(
            f"sobol_indices y: {bad} of {design.n} values are NaN or infinite; the Saltelli estimator needs "
            "every row (rerun or drop the failed points' whole blocks)"
        )
    if np.ptp(y) == 0.0:
        raise ValueError(f"sobol_indices y: all {design.n} values equal {y[0]!r}; indices are undefined")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int) or n_resamples < 2:
        raise ValueError(f"sobol_indices n_resamples: got {n_resamples!r}; expected an integer >= 2")
    if not 0.0 < conf_level < 1.0:
        raise ValueError(f"sobol_indices conf_level: got {conf_level!r}; allowed (0, 1)")
    # SALib seeds its bootstrap only for a truthy seed, so seed=0 would be ignored: pass a Generator instead.
    rng = None if seed is None else np.random.default_rng(seed)
    result = salib_sobol.analyze(
        design.space.salib_problem(),
        y,
        calc_second_order=second_order,
        num_resamples=n_resamples,
        conf_level=conf_level,
        seed=rng,
    )
    names = list(design.space.names)
    table = pd.DataFrame(
        {c: np.asarray(result[c], dtype=float) for c in COLUMNS}, index=pd.Index(names, name="parameter")
    )
    n_base = design.n // (design.space.d * (2 if second_order else 1) + 2)
    table.attrs.update(N=int(n_base), conf_level=conf_level, second_order=second_order)
    if second_order:
        table.attrs["S2"] = pd.DataFrame(result["S2"], index=names, columns=names)
        table.attrs["S2_conf"] = pd.DataFrame(result["S2_conf"], index=names, columns=names)
    logger.debug("sobol_indices: N=%d, d=%d\n%s", table.attrs["N"], design.space.d, table)
    return table


ISHIGAMI_A = 7.0
ISHIGAMI_B = 0.1


def ishigami(x: np.ndarray, a: float = ISHIGAMI_A, b: float = ISHIGAMI_B) -> np.ndarray:
    """Ishigami-Homma function ``sin x1 + a sin^2 x2 + b x3^4 sin x1`` on ``[-pi, pi]^3``; ``x`` is ``(n, 3)``.

    Ishigami & Homma (1990), doi:10.1109/ISUMA.1990.151285.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"ishigami x: got shape {x.shape}; expected (n, 3)")
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_indices(a: float = ISHIGAMI_A, b: float = ISHIGAMI_B) -> Mapping[str, tuple[float, float, float]]:
    """Closed-form first-order (``S1``) and total (``ST``) indices of ``ishigami`` with uniform inputs."""
    pi4, pi8 = math.pi**4, math.pi**8
    v1 = 0.5 * (1.0 + b * pi4 / 5.0) ** 2
    v2 = a**2 / 8.0
    v13 = b**2 * pi8 * (1.0 / 18.0 - 1.0 / 50.0)  # = 8 b^2 pi^8 / 225, the only interaction
    variance = v1 + v2 + v13
    return types.MappingProxyType(
        {"S1": (v1 / variance, v2 / variance, 0.0), "ST": ((v1 + v13) / variance, v2 / variance, v13 / variance)}
    )


ISHIGAMI_ANALYTIC = ishigami_indices()
"""Analytic indices for a=7, b=0.1: S1 = (0.3139, 0.4424, 0), ST = (0.5576, 0.4424, 0.2437)."""
