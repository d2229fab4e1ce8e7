"""Mesh-convergence study: target motion and force against DOFs, P1 and P2, with Richardson extrapolation."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fem.model import simulate
from fem.params import ModelConfig, PhantomParams

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Richardson:
    """Extrapolation of a sequence computed on meshes refined by a constant ratio."""

    value: float
    """The extrapolated (mesh-independent) estimate."""
    order: float
    """The observed order of convergence in the mesh size (``nan`` when the sequence oscillates)."""
    uncertainty: float = 0.0
    """Half-width of the band the mesh-independent value lies in, as far as the sequence tells."""
    method: str = "richardson"


def richardson(coarse: float, medium: float, fine: float, ratio: float) -> Richardson:
    """Richardson extrapolation from three solutions on meshes with sizes ``h, h/ratio, h/ratio^2``.

    The observed order is ``p = log((f_c - f_m) / (f_m - f_f)) / log(ratio)`` and the estimate
    ``f_f + (f_f - f_m) / (ratio^p - 1)`` (Roache, "Verification and Validation in Computational Science
    and Engineering", 1998). Raises ``ValueError`` if the sequence is not monotonically converging.

    >>> r = richardson(1.0 + 0.5**2, 1.0 + 0.25**2, 1.0 + 0.125**2, 2.0)
    >>> round(r.order, 6), round(r.value, 6)
    (2.0, 1.0)
    """
    d1, d2 = coarse - medium, medium - fine
    if d1 == 0 or d2 == 0 or d1 * d2 < 0:
        raise ValueError(
            f"richardson: the sequence {coarse:.6g}, {medium:.6g}, {fine:.6g} does not converge monotonically"
        )
    p = math.log(d1 / d2) / math.log(ratio)
    value = fine + (fine - medium) / (ratio**p - 1.0)
    return Richardson(value, p, abs(value - fine))


@dataclass(frozen=True)
class ConvergenceRow:
    order: int
    refinement: float
    dofs: int
    elements: int
    target_motion_mm: float
    force_n: float
    wall_s: float


def convergence_study(
    params: PhantomParams,
    refinements: Sequence[float],
    orders: Sequence[int] = (1, 2),
    config: ModelConfig | None = None,
) -> list[ConvergenceRow]:
    """Run ``params`` on every (order, refinement) and collect target motion and force at the last step."""
    base = config or ModelConfig()
    rows = []
    for order in orders:
        for ref in refinements:
            r = simulate(params, base.replaced(element_order=order, mesh_refinement=ref))
            rows.append(ConvergenceRow(order, ref, r.dofs, r.elements, r.target_motion_mm, r.force_n, r.wall_s))
            logger.info("P%d refinement %.3g: %d DOFs, motion %.5f mm, force %.5f N", order, ref, r.dofs, r.target_motion_mm, r.force_n)
    return rows


def extrapolate(rows: Sequence[ConvergenceRow], order: int, quantity: str) -> Richardson:
    """Richardson estimate from the three finest meshes of ``order`` (refinements must be geometric)."""
    mine = sorted((r for r in rows if r.order == order), key=lambda r: r.refinement)
    if len(mine) < 3:
        raise ValueError(f"extrapolate: need at least 3 meshes of order {order}, got {len(mine)}")
    c, m, f = mine[-3:]
    ratios = (m.refinement / c.refinement, f.refinement / m.refinement)
    if not np.isclose(*ratios, rtol=1e-3):
        raise ValueError(f"extrapolate: refinements {c.refinement}, {m.refinement}, {f.refinement} are not geometric")
    values = [getattr(r, quantity) for r in (c, m, f)]
    try:
        return richardson(*values, ratios[0])
    except ValueError:
        # Oscillatory convergence (Roache): no order can be fitted; the finest value stands, with the
        # range of the three finest as its uncertainty.
        return Richardson(values[-1], math.nan, max(values) - min(values), "oscillatory: finest value, range of the finest three")
