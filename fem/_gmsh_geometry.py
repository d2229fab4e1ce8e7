"""The phantom as gmsh OCC solids and its mesh-size field, built in the current gmsh model.

Private helper of :mod:`fem.mesh`. Only the symmetric part of the phantom is built (``y >= 0``, and
``x >= 0`` too when the problem is symmetric about ``x = 0``); :mod:`fem.mesh` mirrors the mesh.
All solids are fragmented together so that every interface (skin/gel, gel/target, the indentor rim
circle, the partial-support cut line) is shared by the meshes on both sides.
"""

from __future__ import annotations

import logging
import math

import gmsh
import numpy as np

from fem.geometry import PhantomGeometry
from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM

logger = logging.getLogger(__name__)

SKIN, GEL, TARGET = 0, 1, 2
"""Material indices; the order of ``fem.mesh.MATERIALS``."""

# Mesh sizes at refinement 1; every size below is divided by the refinement, except three caps: the skin
# size by its thickness (no slivers), the target's and the hemisphere's surface sizes by their radii (so
# that the volume checks hold at any refinement). R is the indentor radius, t the skin thickness.
PUNCH_SIZE_PER_RADIUS = 0.5
"""Size on the outer surface within ``PUNCH_ZONE_FACTOR * R`` of the indentor axis, per mm of R: 0.25 mm
for the paper's 2 mm indentor, eight elements across its face for any indentor."""
PUNCH_ZONE_FACTOR = 1.5
RIM_SIZE_PER_RADIUS = 0.4
"""Size along the punch's rim circle r = R (where the contact pressure is singular), per mm of R."""
PUNCH_GRADING = 0.7
"""Growth of the size (mm per mm) away from the punch zone and the rim, into the skin and the gel."""
SKIN_NEAR_FACTOR = 0.5
"""Size in the skin near the indentor, as a fraction of the skin thickness (0.5: two elements through it)."""
SKIN_NEAR_MARGIN_MM = 3.0
"""The skin keeps its near size out to this far beyond the rim (about the bending length of a 1.5 mm skin
20-50 times stiffer than the gel)."""
SKIN_FAR_FACTOR = 3.0
"""Size in the skin far from the indentor, as a multiple of the skin thickness ..."""
SKIN_FAR_MIN_MM = 2.0
"""... but never finer than this (a 0.3 mm skin would otherwise need millions of elements)."""
SKIN_MAX_ASPECT = 3.0
"""Whatever the refinement, the skin size is at most this multiple of the skin thickness (or the
refined ``SKIN_FAR_MIN_MM``, if larger): a much coarser element in the layer is a sliver."""
SKIN_GRADING = 0.4
"""Lateral growth of the skin size from near to far (mm per mm of radial distance)."""
TARGET_SIZE_MM = 2.0
"""On the target's surface ..."""
TARGET_MAX_REL = 0.2
"""... and, whatever the refinement, at most this fraction of the target radius (keeps its volume)."""
TARGET_GRADING = 1.0
"""Growth away from the target surface, inside and outside it."""
GEL_GRADING = 1.0
"""Growth of the size with depth below the skin."""
SPHERE_MAX_REL = 0.15
"""Whatever the refinement, the hemisphere's skin size is at most this fraction of its radius (keeps its
volume, as ``TARGET_MAX_REL`` does the target's)."""
CUT_SIZE_MM = 0.8
"""Along the partial support's cut line on the back face (where the support ends: a stress singularity) ..."""
CUT_GRADING = 0.5
"""... growing with the distance from that line. Without it the production motion of the partial-support cube
was 7-9 % low and jittered by 2-4 % between meshes (fem-1.1)."""
FAR_SIZE_MM = {"cube": 10.0, "hemisphere": 16.0}
"""Largest size, reached far from the indentor, the skin and the target."""


def build_phantom(g: PhantomGeometry) -> dict[int, int]:
    """Build the fragmented solids of the symmetric part of phantom ``g`` in the current gmsh model.

    Parameters
    ----------
    g
        Where the phantom, indentor, target and support cut are.

    Returns
    -------
    dict
        gmsh volume tag -> material index (``SKIN``, ``GEL`` or ``TARGET``).
    """
    occ = gmsh.model.occ
    t, R = g.skin_thickness_mm, g.indentor_radius_mm
    if g.geometry == "cube":
        half = 0.5 * CUBE_SIZE_MM
        x0 = 0.0 if g.symmetric_x else -half
        gel = occ.addBox(x0, 0.0, 0.0, half - x0, half, CUBE_SIZE_MM)
        skin = occ.addBox(x0, 0.0, CUBE_SIZE_MM, half - x0, half, t)
        plug_length = t + 2.0
    else:
        outer = HEMISPHERE_RADIUS_MM + t
        # Quarter balls: polar angle from the equator (z = 0) up, azimuth 0..pi (y >= 0).
        gel = occ.addSphere(0.0, 0.0, 0.0, HEMISPHERE_RADIUS_MM, -1, 0.0, 0.5 * math.pi, math.pi)
        shell = occ.addSphere(0.0, 0.0, 0.0, outer, -1, 0.0, 0.5 * math.pi, math.pi)
        skin = occ.cut([(3, shell)], [(3, gel)], removeObject=True, removeTool=False)[0][0][1]
        # Through the shell along the axis: the deepest point of the inner sphere on the cylinder r = R.
        inner_x = math.sqrt(HEMISPHERE_RADIUS_MM**2 - (g.axis_origin[2] + R) ** 2)
        plug_length = g.axis_origin[0] - inner_x + 2.0
    # The indentor cylinder, from 1 mm outside the skin through it; the parts outside the skin are dropped.
    start = g.axis_origin - 1.0 * g.axis
    cyl = occ.addCylinder(*start, *(plug_length * g.axis), R)
    _, piece_map = occ.fragment([(3, skin)], [(3, cyl)])
    skin_parts = list(piece_map[0])
    occ.remove([dt for dt in piece_map[1] if dt not in skin_parts], recursive=True)

    # The target's centre lies on the symmetry plane(s): a half (quarter) ball, azimuth 0..pi (0..pi/2).
    azimuth = 0.5 * math.pi if g.symmetric_x else math.pi
    target = occ.addSphere(*g.target_center, g.target_radius_mm, -1, -0.5 * math.pi, 0.5 * math.pi, azimuth)

    objects = [(3, gel), (3, target), *skin_parts]  # input index 0: gel, 1: target, 2...: skin
    tools = []
    if g.support_cut_mm is not None:
        c = g.support_cut_mm
        y_end = CUBE_SIZE_MM / 2 if g.geometry == "cube" else math.sqrt((HEMISPHERE_RADIUS_MM + t) ** 2 - c * c)
        tools.append((1, occ.addLine(occ.addPoint(c, 0.0, 0.0), occ.addPoint(c, y_end, 0.0))))
    _, frag_map = occ.fragment(objects, tools)
    occ.synchronize()

    # Each piece's material from the inputs it came from; the target lies inside the gel and wins.
    materials: dict[int, int] = {}
    for i, children in enumerate(frag_map[: len(objects)]):
        material = GEL if i == 0 else TARGET if i == 1 else SKIN
        for dim, tag in children:
            if dim == 3 and materials.get(tag) != TARGET:
                materials[tag] = material
    volumes = {tag for _, tag in gmsh.model.getEntities(3)}
    if volumes != set(materials):
        raise RuntimeError(f"volumes {sorted(volumes)} do not match the fragment's pieces {sorted(materials)}")
    logger.debug("phantom %s: %d volumes, materials %s", g.geometry, len(volumes), materials)
    return materials


def _distance_expressions(g: PhantomGeometry) -> tuple[str, str]:
    """gmsh MathEval expressions for the distance from the indentor axis and the depth below the skin."""
    rel = [f"({c}-({float(o)!r}))" for c, o in zip("xyz", g.axis_origin)]
    along = "(" + "+".join(f"{r}*({float(a)!r})" for r, a in zip(rel, g.axis)) + ")"
    rho = f"Sqrt(Max({'+'.join(r + '^2' for r in rel)}-{along}^2,0))"
    if g.geometry == "cube":
        depth = f"({CUBE_SIZE_MM + g.skin_thickness_mm!r}-z)"
    else:
        depth = f"({HEMISPHERE_RADIUS_MM + g.skin_thickness_mm!r}-Sqrt(x^2+y^2+z^2))"
    return rho, depth


def set_size_field(g: PhantomGeometry, refinement: float) -> float:
    """Install the background mesh-size field for phantom ``g``; return the largest size (mm).

    One MathEval field, the minimum of: the punch zone and the rim circle (each growing with the distance
    from them), the skin (near and far size, growing with depth below it), the target's surface (growing
    with the distance from it), the partial support's cut line, and the far size. Distances are analytic, so no sampling is involved.
    """
    t, R, target_radius_mm = g.skin_thickness_mm, g.indentor_radius_mm, g.target_radius_mm
    rho, depth = _distance_expressions(g)
    dpos = f"Max({depth},0)"
    k = 1.0 / refinement
    zone = f"Sqrt(Max({rho}-{PUNCH_ZONE_FACTOR * R!r},0)^2+{dpos}^2)"
    rim = f"Sqrt(({rho}-{R!r})^2+{dpos}^2)"
    skin_near, skin_far = SKIN_NEAR_FACTOR * t, max(SKIN_FAR_FACTOR * t, SKIN_FAR_MIN_MM)
    skin_lateral = f"Min({skin_far!r},{skin_near!r}+{SKIN_GRADING!r}*Max({rho}-{R + SKIN_NEAR_MARGIN_MM!r},0))"
    cx, cy, cz = (float(v) for v in g.target_center)
    d_target = f"Abs(Sqrt((x-({cx!r}))^2+(y-({cy!r}))^2+(z-({cz!r}))^2)-{target_radius_mm!r})"
    h_target = min(TARGET_SIZE_MM * k, TARGET_MAX_REL * target_radius_mm)
    far = FAR_SIZE_MM[g.geometry] * k
    skin_cap = min(far, max(SKIN_MAX_ASPECT * t, SKIN_FAR_MIN_MM * k))
    if g.geometry == "hemisphere":
        skin_cap = min(skin_cap, SPHERE_MAX_REL * HEMISPHERE_RADIUS_MM)
    terms = [
        f"{k!r}*({PUNCH_SIZE_PER_RADIUS * R!r}+{PUNCH_GRADING!r}*{zone})",
        f"{k!r}*({RIM_SIZE_PER_RADIUS * R!r}+{PUNCH_GRADING!r}*{rim})",
        f"Min({skin_cap!r},{k!r}*{skin_lateral})+{k * GEL_GRADING!r}*Max({depth}-{t!r},0)",
        f"{h_target!r}+{k * TARGET_GRADING!r}*{d_target}",
        f"{far!r}",
    ]
    if g.support_cut_mm is not None:  # the cut line x = c on the supported face z = 0
        terms.append(f"{k * CUT_SIZE_MM!r}+{k * CUT_GRADING!r}*Sqrt((x-({float(g.support_cut_mm)!r}))^2+z^2)")
    field = gmsh.model.mesh.field
    tag = field.add("MathEval")
    field.setString(tag, "F", "Min(" + ",".join(terms) + ")")
    field.setAsBackgroundMesh(tag)
    return far


def mesh_options(max_size: float) -> None:
    """Options for a quality linear-tetrahedron mesh sized only by the background field."""
    for name, value in {
        "General.Terminal": 0,
        "General.Verbosity": 1,
        "General.NumThreads": 1,
        "Mesh.MeshSizeExtendFromBoundary": 0,
        "Mesh.MeshSizeFromPoints": 0,
        "Mesh.MeshSizeFromCurvature": 0,
        "Mesh.MeshSizeMax": max_size,
        "Mesh.Algorithm": 6,  # Frontal-Delaunay surfaces
        # Delaunay volumes: on the thin skin layer HXT (10) was up to 30x slower and left worse elements.
        "Mesh.Algorithm3D": 1,
        "Mesh.Optimize": 1,
        "Mesh.ElementOrder": 1,
    }.items():
        gmsh.option.setNumber(name, value)


def extract_tetrahedra(materials: dict[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes ``(n, 3)``, tetrahedra ``(ne, 4)`` (0-based node indices) and their materials from the mesh."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    points = np.asarray(coords, dtype=float).reshape(-1, 3)
    index = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    tets, mats = [], []
    for tag, mat in sorted(materials.items()):
        _, nodes = gmsh.model.mesh.getElementsByType(4, tag)
        conn = index[np.asarray(nodes, dtype=np.int64).reshape(-1, 4)]
        tets.append(conn)
        mats.append(np.full(len(conn), mat, dtype=np.int8))
    t = np.vstack(tets)
    if (t < 0).any():
        raise RuntimeError("a tetrahedron refers to a node gmsh did not return")
    return points, t, np.concatenate(mats)
