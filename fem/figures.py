"""Figures of FE results, drawn with matplotlib's object API (no pyplot state, no display needed)."""

from __future__ import annotations

import io
import logging
import os
from collections.abc import Mapping
from pathlib import Path

from matplotlib.figure import Figure

from fem.io import atomic_write_bytes
from fem.result import FEResult

logger = logging.getLogger(__name__)


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=150, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


def plot_motion_curves(
    results: Mapping[str, FEResult],
    path: str | os.PathLike[str],
    *,
    labels: Mapping[str, str] | None = None,
) -> Path:
    """Target motion against indentation depth, one dashed curve per run (the FE half of the paper's Fig. 8).

    Parameters
    ----------
    results
        Runs to draw, keyed by name; failed runs (no load steps) are left out of the plot.
    path
        Output file; the format follows its suffix (``.png``, ``.pdf``, ``.svg``). Written atomically.
    labels
        Legend text per key of ``results``; keys without a label are shown as they are.

    Returns
    -------
    Path
        The file written.
    """
    labels = dict(labels or {})
    fig = Figure(figsize=(5.0, 3.8))
    ax = fig.add_subplot()
    drawn = 0
    for name, result in results.items():
        if not result.steps:
            logger.warning("plot_motion_curves: %s has no load steps (%s); left out", name, result.failure_reason)
            continue
        depth = [0.0] + [s.indentation_mm for s in result.steps]
        motion = [0.0] + [s.target_motion_mm for s in result.steps]
        ax.plot(depth, motion, linestyle="--", marker="o", markersize=2.5, label=labels.get(name, name))
        drawn += 1
    ax.set_xlabel("indentation (mm)")
    ax.set_ylabel("target motion (mm)")
    ax.set_title("FE target motion (in-plane, mean over the target boundary)", fontsize="medium")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend(frameon=False)
    return _save(fig, path)


def plot_section(solution, path: str | os.PathLike[str], *, deformed: bool = True) -> Path:  # noqa: ANN001
    """The deformed section through the target on the image plane ``y = 0`` (the paper's Fig. 5B): displacement
    magnitude, the target at rest (dashed) and displaced (solid) with its displacement arrow, the indentor face
    at its final depth.

    The mesh is mirror-symmetric about ``y = 0``, so the section is a set of mesh facets and the field is
    drawn at its nodes without interpolation. Contour levels fall on round numbers (``MaxNLocator``), so the
    colourbar reads 0, 0.2, 0.4 ... mm. ``solution`` is a ``fem.model.Solution`` with its field kept.
    """
    import numpy as np
    from matplotlib.patches import Circle
    from matplotlib.ticker import MaxNLocator
    from matplotlib.tri import Triangulation

    if solution.displacement is None:
        raise ValueError("plot_section: the solution holds no displacement field (solve with keep_field=True)")
    mesh, g = solution.mesh.mesh, solution.mesh.geometry
    on_plane = np.abs(mesh.p[1]) < 1e-9
    facets = mesh.facets[:, on_plane[mesh.facets].all(axis=0)]
    u = solution.displacement[:, : mesh.p.shape[1]]  # vertex DOFs come first in scikit-fem's numbering
    magnitude = np.linalg.norm(u, axis=0)
    # Plot in the image frame: lateral to the right, indentation downward as in an ultrasound image.
    lateral, depth = g.lateral @ mesh.p, g.axis @ (mesh.p - g.axis_origin[:, None])
    if deformed:
        lateral, depth = lateral + g.lateral @ u, depth + g.axis @ u
    tri = Triangulation(lateral, depth, facets.T)
    fig = Figure(figsize=(6.4, 5.2), constrained_layout=True)
    ax = fig.add_subplot()
    levels = MaxNLocator(nbins=12).tick_values(0.0, max(float(magnitude.max()), 1e-12))
    levels = levels[levels <= magnitude.max() + 1e-12 * (levels[1] - levels[0]) + (levels[1] - levels[0])]
    cs = ax.tricontourf(tri, magnitude, levels=levels, cmap="viridis", extend="neither")
    bar = fig.colorbar(cs, ax=ax, label="displacement magnitude (mm)", shrink=0.9)
    bar.set_ticks(levels[::2] if len(levels) > 8 else levels)
    res = solution.result
    centre = np.array([float(g.lateral @ g.target_center), float(g.axis @ (g.target_center - g.axis_origin))])
    du, dv, _ = res.final.centroid_displacement_mm
    moved = centre + np.array([du, dv])
    ax.add_patch(Circle(tuple(centre), g.target_radius_mm, fill=False, color="white", lw=0.8, ls="--"))
    ax.add_patch(Circle(tuple(moved), g.target_radius_mm, fill=False, color="white", lw=1.2))
    ax.plot([], [], color="0.3", lw=0.8, ls="--", label="target at rest")
    ax.plot([], [], color="0.3", lw=1.2, label="target displaced (arrow: its centre's motion)")
    ax.annotate("", xy=tuple(moved), xytext=tuple(centre),
                arrowprops={"arrowstyle": "-|>", "color": "#ff5a36", "lw": 1.6, "shrinkA": 0, "shrinkB": 0, "mutation_scale": 12})
    ax.axhline(g.skin_thickness_mm, color="white", lw=0.6, ls=":")
    r, c = g.indentor_radius_mm, float(g.lateral @ g.axis_origin)  # the face on the needle's line, at its final depth
    face = float(g.axis @ (g.first_contact - g.axis_origin)) + (res.final.indentation_mm if deformed else 0.0)
    ax.plot([c - r, c + r], [face, face], color="red", lw=3, solid_capstyle="butt", label="indentor face")
    ax.set_title(f"{res.params.geometry}, {res.params.support} support: {res.final.indentation_mm:g} mm indentation"
                 + (" (deformed, to scale)" if deformed else "") + f"\ntarget motion {res.target_motion_mm:.3f} mm; its centre "
                 f"moved {du:+.3f} mm laterally, {dv:+.3f} mm axially", fontsize="small")
    ax.set_xlabel("lateral (mm)")
    ax.set_ylabel("depth below the skin along the indentor axis (mm)")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=3, fontsize="small", frameon=False)
    return _save(fig, path)
