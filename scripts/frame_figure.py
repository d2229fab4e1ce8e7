"""The phantoms' coordinate frame and the planner's terms, drawn: ``docs/figures/frame.png``.

    .venv/bin/python scripts/frame_figure.py [--out docs/figures/frame.png]

Two panels, each the section ``y = 0`` through the needle axis (the image plane): the cube, indented along
``-z`` at the centre of its skin face, and the hemisphere, indented along ``-x`` at 20 mm above its base. The
phantoms' outlines, the origin, the axes and the target's depth come from ``fem.params`` and
``fem.geometry`` (to scale, the defaults). The target's offset, the entry shift and the target's displacement
are illustrative values, enlarged so that they can be read: the figure explains the terms, it is not a plan.
Matplotlib's ``Figure`` API only (no pyplot state), so the script runs headless.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle, Wedge

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fem.geometry import phantom_geometry  # noqa: E402
from fem.params import CUBE_SIZE_MM, HEMISPHERE_INDENT_HEIGHT_MM, HEMISPHERE_RADIUS_MM, PhantomParams  # noqa: E402

OFFSET_MM = {"cube": 5.0, "hemisphere": 6.0}
"""Illustrative target offsets (enlarged; the paper's are 0, 2.5 and 5 mm)."""
SHIFT_MM = 3.0
"""Illustrative entry shift, and so the lateral displacement u that it compensates (enlarged)."""
AXIAL_MM = 2.0
"""Illustrative axial displacement v, and so the depth correction (enlarged)."""

GEL, SKIN, TARGET = "#dfe9f3", "#e8b08c", "#9a6fb0"
NAIVE, PLANNED, AXES, IMAGE = "#1f77b4", "#d62728", "#222222", "#2a8c3c"
FONT = 9


def _arrow(ax, start, end, color=AXES, lw=1.4, style="-|>"):
    ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle=style, color=color, lw=lw,
                                                          shrinkA=0, shrinkB=0))


def _dimension(ax, start, end, text, color=AXES, offset=(0.0, 0.0), ha="center", va="center"):
    """A two-headed dimension line from ``start`` to ``end`` with its label beside its middle."""
    _arrow(ax, start, end, color=color, lw=1.0, style="<|-|>")
    mid = (0.5 * (start[0] + end[0]) + offset[0], 0.5 * (start[1] + end[1]) + offset[1])
    ax.text(*mid, text, color=color, fontsize=FONT, ha=ha, va=va)


def _point(ax, xy, color, text, text_xy, ha="left"):
    ax.plot(*xy, "o", color=color, ms=6, zorder=6)
    ax.annotate(text, xy=xy, xytext=text_xy, fontsize=FONT, color=color, ha=ha, va="center",
                arrowprops=dict(arrowstyle="-", color=color, lw=0.8, shrinkA=2, shrinkB=3))


def _axes_symbol(ax, origin, first, second, labels, color, length=6.0, out_label=None):
    """Two in-plane unit arrows from ``origin`` and the out-of-plane axis as a circled cross (into the page)."""
    o = np.asarray(origin, float)
    for direction, label in zip((first, second), labels):
        tip = o + length * np.asarray(direction, float)
        _arrow(ax, tuple(o), tuple(tip), color=color, lw=1.6)
        ax.text(*(tip + 1.1 * np.asarray(direction, float)), label, color=color, fontsize=FONT + 1,
                ha="center", va="center", fontweight="bold")
    if out_label:
        ax.plot(*o, marker="o", ms=9, mfc="white", mec=color, mew=1.2, zorder=7)
        ax.plot(*o, marker="x", ms=6, color=color, mew=1.2, zorder=8)
        ax.text(o[0] - 1.2, o[1] - 1.6, out_label, color=color, fontsize=FONT, ha="right", va="top")


def _needle(ax, entry, direction, lateral, diameter, length=7.0):
    """The needle's flat end (the FE model's indentor) resting on the entry point, drawn outside the skin."""
    e, d, l = (np.asarray(v, float) for v in (entry, direction, lateral))
    half = 0.5 * diameter
    corners = [e + half * l, e - half * l, e - half * l - length * d, e + half * l - length * d]
    ax.add_patch(Polygon(corners, closed=True, fc="#bbbbbb", ec="#444444", lw=1.0, zorder=5))
    _arrow(ax, tuple(e - (length + 5.0) * d), tuple(e - (length + 0.5) * d), color="#444444", lw=1.6)


def _plan_overlay(ax, geometry: str, params: PhantomParams, labels: dict) -> None:
    """Target at rest and displaced, naive and planned entries and paths, and the dimension lines."""
    g = phantom_geometry(params)
    axis, lateral = g.axis[[0, 2]], g.lateral[[0, 2]]
    origin = g.reference_origin[[0, 2]]
    o, d, r = params.offset_mm, params.target_depth_mm, params.target_radius_mm
    centre = g.target_center[[0, 2]]
    naive_ref = origin + o * lateral  # in the reference plane, where target_depth_mm counts from

    def on_skin(entry: float) -> np.ndarray:  # the entry point on the skin itself (curved on the hemisphere)
        return phantom_geometry(params.replaced(entry_mm=entry)).axis_origin[[0, 2]]

    naive, planned = on_skin(o), on_skin(o + SHIFT_MM)
    moved = centre + SHIFT_MM * lateral + AXIAL_MM * axis  # u = entry shift: the moved target on the needle path
    tip = origin + (o + SHIFT_MM) * lateral + (d + AXIAL_MM) * axis

    ax.add_patch(Circle(tuple(centre), r, fc=TARGET, ec="#5b3a70", lw=1.2, alpha=0.85, zorder=3))
    ax.add_patch(Circle(tuple(moved), r, fc="none", ec="#5b3a70", lw=1.2, ls="--", zorder=4))
    ax.plot(*centre, "+", color="white", ms=8, mew=1.5, zorder=4)
    _arrow(ax, tuple(centre), tuple(moved), color="#5b3a70", lw=1.3)
    ax.text(*(0.5 * (centre + moved) + labels["uv_text"]), "target displacement\n(u, v) at the planned entry",
            fontsize=FONT, color="#5b3a70", ha=labels["uv_ha"], va="center")

    ax.plot(*zip(naive, centre), ls=":", color=NAIVE, lw=1.5, zorder=4)
    ax.plot(*zip(planned, tip), ls="-", color=PLANNED, lw=1.5, zorder=4)
    ax.plot(*tip, marker="v" if geometry == "cube" else "<", color=PLANNED, ms=7, zorder=6)
    _needle(ax, planned, axis, lateral, params.indentor_diameter_mm)

    _point(ax, tuple(naive), NAIVE, "naive entry\n(straight above the target)", labels["naive_text"], labels["naive_ha"])
    _point(ax, tuple(planned), PLANNED, "planned entry\n(entry_point_mm)", labels["planned_text"], labels["planned_ha"])

    # offset_mm: from the reference line to the target's centre, along lateral_axis.
    at = centre + labels["offset_at"] * axis
    _dimension(ax, tuple(at - o * lateral), tuple(at), "offset_mm", offset=labels["offset_text"], ha=labels["offset_ha"])
    # entry shift: from the naive entry to the planned one, along lateral_axis, between the two needle paths.
    inside = labels["shift_in"] * axis
    _dimension(ax, tuple(naive + inside), tuple(planned + inside), "entry_shift_mm", color=PLANNED,
               offset=labels["shift_text"], ha=labels["shift_ha"])
    # Depths along the needle from the reference surface (skin surface / plane x = x0).
    side = labels["depth_side"] * lateral
    _dimension(ax, tuple(naive_ref + side), tuple(centre + side), "target_depth_mm", color=NAIVE,
               offset=labels["depth_text"], ha=labels["depth_ha"])
    side2 = labels["insert_side"] * lateral
    _dimension(ax, tuple(planned + side2), tuple(tip + side2), "insertion_depth_mm\n(from the entry point)",
               color=PLANNED, offset=labels["insert_text"], ha=labels["insert_ha"])


def draw_cube(ax) -> None:
    p = PhantomParams(offset_mm=OFFSET_MM["cube"])
    t, half, top = p.skin_thickness_mm, 0.5 * CUBE_SIZE_MM, CUBE_SIZE_MM + p.skin_thickness_mm
    ax.add_patch(Rectangle((-half, 0.0), CUBE_SIZE_MM, CUBE_SIZE_MM, fc=GEL, ec="#6b8fb3", lw=1.0))
    ax.add_patch(Rectangle((-half, CUBE_SIZE_MM), CUBE_SIZE_MM, t, fc=SKIN, ec="#a0603a", lw=1.0))
    ax.add_patch(Rectangle((-half, -2.0), CUBE_SIZE_MM, 2.0, fc="white", ec="#555555", hatch="////", lw=0.8))
    ax.text(0.0, -3.2, "back face z = 0, supported (partial support frees x > 20 - 40 f mm,\n"
            "f = support_removed_fraction)", fontsize=FONT, ha="center", va="top")
    ax.text(-half + 0.8, CUBE_SIZE_MM + 0.5 * t, f"skin, {t:g} mm", fontsize=FONT, va="center")
    ax.text(13.0, 3.0, "gel", fontsize=FONT + 1)
    ax.plot([0, 0], [-2.0, top + 22.0], ls="--", color="#777777", lw=0.9)
    ax.text(-0.6, top + 21.0, "skin face's centre line\n(the reference line, x = 0)", fontsize=FONT,
            ha="right", va="top", color="#555555")
    ax.plot(0.0, 0.0, "ko", ms=5, zorder=8)
    ax.text(-0.8, 0.8, "O", fontsize=FONT + 1, ha="right", va="bottom", fontweight="bold")
    _axes_symbol(ax, (0.0, 0.0), (1.0, 0.0), (0.0, 1.0), ("x", "z"), AXES, length=7.0, out_label="y")
    _plan_overlay(ax, "cube", p, {
        "uv_text": (3.0, -6.0), "uv_ha": "left",
        "naive_text": (-17.0, top + 6.0), "naive_ha": "left",
        "planned_text": (14.0, top + 8.5), "planned_ha": "left",
        "offset_at": -7.0, "offset_text": (0.0, 1.4), "offset_ha": "center",
        "shift_in": 4.0, "shift_text": (2.2, 0.0), "shift_ha": "left",
        "depth_side": -12.0, "depth_text": (-1.0, 0.0), "depth_ha": "right",
        "insert_side": 13.0, "insert_text": (1.0, 0.0), "insert_ha": "left",
    })
    _axes_symbol(ax, (-14.0, 9.0), (1.0, 0.0), (0.0, -1.0), ("u", "v"), IMAGE, length=5.0, out_label="w")
    ax.text(-14.0, 13.0, "image frame", color=IMAGE, fontsize=FONT, ha="center")
    ax.text(21.5, 1.0, "needle_direction = (0, 0, -1)\nlateral_axis = (1, 0, 0)", fontsize=FONT, va="bottom")
    ax.set_xlim(-31.0, 44.0)
    ax.set_ylim(-9.0, top + 24.0)
    ax.set_title(f"Cube (cases 1 and 2): {CUBE_SIZE_MM:g} mm gel, section y = 0; O at the centre of the back face",
                 fontsize=FONT + 1)


def draw_hemisphere(ax) -> None:
    p = PhantomParams(geometry="hemisphere", offset_mm=OFFSET_MM["hemisphere"])
    t, R, h = p.skin_thickness_mm, HEMISPHERE_RADIUS_MM, HEMISPHERE_INDENT_HEIGHT_MM
    x0 = math.sqrt((R + t) ** 2 - h**2)
    ax.add_patch(Wedge((0.0, 0.0), R + t, 0.0, 180.0, width=t, fc=SKIN, ec="#a0603a", lw=1.0))
    ax.add_patch(Wedge((0.0, 0.0), R, 0.0, 180.0, fc=GEL, ec="#6b8fb3", lw=1.0))
    ax.add_patch(Rectangle((-(R + t), -2.5), 2 * (R + t), 2.5, fc="white", ec="#555555", hatch="////", lw=0.8))
    ax.text(22.0, -3.7, "flat base z = 0, supported\n(partial support frees the far side,\nx < x_cut, by area fraction f)",
            fontsize=FONT, ha="center", va="top")
    ax.text(2.0, 3.0, "gel", fontsize=FONT + 1)
    ax.annotate(f"skin, {t:g} mm", xy=(R * math.cos(1.2) + 0.7, R * math.sin(1.2) + 0.5), xytext=(26.0, 54.0),
                fontsize=FONT, arrowprops=dict(arrowstyle="-", lw=0.8))
    ax.plot([-2.0, x0 + 24.0], [h, h], ls="--", color="#777777", lw=0.9)
    ax.text(x0 + 23.5, h - 0.8, f"the reference line\n(z = {h:g} mm, entry_mm = 0)", fontsize=FONT, ha="right", va="top",
            color="#555555")
    ax.plot([x0, x0], [h - 12.0, h + 22.0], ls="-.", color="#777777", lw=0.9)
    ax.text(x0 + 0.6, h - 11.5, f"plane x = x0 = {x0:.2f} mm,\nwhere the reference line\nmeets the skin:\n"
            "depths count from it", fontsize=FONT, ha="left", va="top", color="#555555")
    ax.plot(0.0, 0.0, "ko", ms=5, zorder=8)
    ax.text(-0.8, 0.8, "O", fontsize=FONT + 1, ha="right", va="bottom", fontweight="bold")
    _axes_symbol(ax, (0.0, 0.0), (1.0, 0.0), (0.0, 1.0), ("x", "z"), AXES, length=7.0, out_label="y")
    _plan_overlay(ax, "hemisphere", p, {
        "uv_text": (-6.0, 4.0), "uv_ha": "right",
        "naive_text": (x0 + 4.0, h + 2.5), "naive_ha": "left",
        "planned_text": (x0 + 16.0, h + 13.5), "planned_ha": "left",
        "offset_at": -6.0, "offset_text": (1.0, 0.0), "offset_ha": "left",
        "shift_in": 8.0, "shift_text": (0.0, 3.2), "shift_ha": "center",
        "depth_side": 13.0, "depth_text": (0.0, 1.3), "depth_ha": "center",
        "insert_side": -15.0, "insert_text": (0.0, -2.4), "insert_ha": "center",
    })
    _axes_symbol(ax, (10.0, 42.0), (0.0, 1.0), (-1.0, 0.0), ("u", "v"), IMAGE, length=5.0, out_label="w")
    ax.text(12.0, 38.0, "image frame", color=IMAGE, fontsize=FONT, ha="left")
    ax.text(46.0, 50.0, "needle_direction = (-1, 0, 0)\nlateral_axis = (0, 0, 1)", fontsize=FONT, va="bottom")
    ax.set_xlim(-12.0, x0 + 24.0)
    ax.set_ylim(-12.0, R + t + 8.0)
    ax.set_title(f"Hemisphere (case 3): {2 * R:g} mm gel, section y = 0; O at the centre of the flat base",
                 fontsize=FONT + 1)


def make_figure() -> Figure:
    fig = Figure(figsize=(16.0, 7.6), layout="constrained")
    left, right = fig.subplots(1, 2)
    for ax in (left, right):
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)", fontsize=FONT)
        ax.set_ylabel("z (mm)", fontsize=FONT)
        ax.tick_params(labelsize=FONT - 1)
        ax.grid(True, lw=0.3, alpha=0.5)
    draw_cube(left)
    draw_hemisphere(right)
    fig.suptitle("The phantom's frame (x, y, z; y into the page), the image frame (u lateral, v axial into the tissue, "
                 "w out of plane) and the planner's aim. Phantoms to scale; offset, entry shift and (u, v) enlarged.",
                 fontsize=FONT + 1)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "frame.png")
    ap.add_argument("--dpi", type=int, default=130)
    args = ap.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    make_figure().savefig(args.out, dpi=args.dpi)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
