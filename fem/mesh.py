"""Tetrahedral meshes of the phantoms: gmsh OCC solids, fragmented so every interface conforms, mirrored.

The problem is mirror-symmetric about the image plane ``y = 0`` (and about ``x = 0`` too when
``PhantomGeometry.symmetric_x``), so gmsh meshes only the half (or quarter) and the mesh is mirrored here,
which makes the full mesh exactly symmetric. Mesh sizes are set in :mod:`fem._gmsh_geometry`.

>>> from fem.params import PhantomParams
>>> pm = mesh_phantom(PhantomParams(), refinement=0.3)
>>> sorted(mesh_summary(pm)["elements"]) == sorted(MATERIALS)
True
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import gmsh
import numpy as np
import skfem

from fem import _gmsh_geometry as geo
from fem.errors import MeshGenerationError
from fem.geometry import PhantomGeometry, phantom_geometry
from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM, PhantomParams

logger = logging.getLogger(__name__)

MATERIALS = ("skin", "gel", "target")
"""Material names; ``PhantomMesh.material`` holds indices into this tuple."""

SYMMETRY_SNAP_MM = 1e-9
"""Nodes closer than this to a symmetry plane are put exactly on it before mirroring."""
FACET_REL_TOL = 1e-6
"""Relative tolerance for a facet vertex to lie on the outer surface or the supported face."""
TOTAL_VOLUME_REL_TOL = 0.01
TARGET_VOLUME_REL_TOL = 0.03
VOLUME_FLOOR_REL = 1e-12
"""An element's volume must exceed this fraction of the mean element volume."""

_GMSH_LOCK = threading.Lock()
"""gmsh keeps one global state per process: one mesh at a time."""


@dataclass(frozen=True)
class PhantomMesh:
    """A meshed phantom: linear tetrahedra in mm, their materials and the boundary parts the model loads.

    ``mesh`` also carries the same sets by name: boundaries ``"surface"`` and ``"support"`` and one
    subdomain per material.
    """

    mesh: skfem.MeshTet
    """Linear tetrahedra, all positively oriented, coordinates in mm."""
    material: np.ndarray
    """``(n_elements,)`` int8 indices into ``MATERIALS``."""
    surface_facets: np.ndarray
    """Indices into ``mesh.facets`` of the outer skin surface (cube ``z = 40 + t``; hemisphere
    ``r = 50 + t``, ``z > 0``)."""
    support_facets: np.ndarray
    """Facets of the supported part of the back face (``z = 0``): all of it, or with partial support the
    part that stays supported (cube ``x < support_cut_mm``, hemisphere ``x > support_cut_mm``)."""
    geometry: PhantomGeometry
    mesh_s: float
    """Wall time spent meshing (s)."""


def mesh_phantom(params: PhantomParams, refinement: float = 1.0) -> PhantomMesh:
    """Mesh the phantom described by ``params``.

    Parameters
    ----------
    params
        The phantom.
    refinement
        Every mesh size is divided by it (1 = production, 0.5 = coarse, 2 = fine).

    Returns
    -------
    PhantomMesh

    Raises
    ------
    ValueError
        If ``refinement`` is not a positive number.
    MeshGenerationError
        If gmsh fails or the mesh fails its checks (inverted elements, missing material, wrong volume).
    """
    if isinstance(refinement, bool) or not isinstance(refinement, (int, float)) or not refinement > 0:
        raise ValueError(f"mesh_phantom.refinement: got {refinement!r}; expected a positive number")
    if not math.isfinite(refinement):
        raise ValueError(f"mesh_phantom.refinement: got {refinement!r}; expected a finite number")
    g = phantom_geometry(params)
    start = time.perf_counter()
    points, tets, material = _mesh_half(g, float(refinement))
    if g.symmetric_x:
        points, tets, material = _mirrored(points, tets, material, axis=0)
    points, tets, material = _mirrored(points, tets, material, axis=1)
    mesh, surface, support = _skfem_mesh(points, tets, material, g)
    pm = PhantomMesh(mesh, material, surface, support, g, time.perf_counter() - start)
    check_phantom_mesh(pm)
    logger.info(
        "meshed %s phantom (refinement %g): %d nodes, %d tetrahedra in %.2f s",
        g.geometry, refinement, pm.mesh.nvertices, pm.mesh.nelements, pm.mesh_s,
    )
    return pm


@contextmanager
def gmsh_model(name: str, what: str) -> Iterator[None]:
    """One gmsh model, alone in the process: gmsh's failures become ``MeshGenerationError`` naming ``what``.

    A caller's own gmsh session is left running (only this model is removed); else the session is ours.
    """
    with _GMSH_LOCK:
        owner = not gmsh.isInitialized()
        model_added = False
        try:
            if owner:
                # interruptible=True would install a SIGINT handler: that fails outside the main thread, and
                # gmsh never restores the process's own handler afterwards.
                gmsh.initialize(readConfigFiles=False, interruptible=False)
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.logger.start()
            gmsh.model.add(name)
            model_added = True
            yield
        except Exception as exc:
            # gmsh raises a bare Exception carrying its last error, the builders a RuntimeError. Anything
            # else is a bug, not a mesh failure, and propagates.
            if type(exc) not in (Exception, RuntimeError):
                raise
            raise MeshGenerationError(f"gmsh failed on the {what}: {exc}") from exc
        finally:
            if gmsh.isInitialized():
                for message in gmsh.logger.get():
                    if message.startswith(("Warning", "Error")):
                        logger.debug("gmsh: %s", message)
                gmsh.logger.stop()
                if owner:
                    gmsh.finalize()
                elif model_added:
                    gmsh.model.remove()


def _mesh_half(g: PhantomGeometry, refinement: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mesh the symmetric part in gmsh; nodes ``(n, 3)``, positively oriented tets ``(ne, 4)``, materials."""
    with gmsh_model(f"phantom-{g.geometry}", f"{g.geometry} phantom"):
        materials = geo.build_phantom(g)
        geo.mesh_options(geo.set_size_field(g, refinement))
        gmsh.model.mesh.generate(3)
        points, tets, material = geo.extract_tetrahedra(materials)
    # Orientation is only vertex order: put every tet's positive side out (degenerate ones fail the checks).
    flip = _signed_volumes(points.T, tets.T) < 0
    tets[flip] = tets[flip][:, [1, 0, 2, 3]]
    return points, tets, material


def _mirrored(
    points: np.ndarray, tets: np.ndarray, material: np.ndarray, axis: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mirror a mesh lying in ``coord[axis] >= 0`` about the plane ``coord[axis] = 0``, merging its nodes."""
    points = points.copy()
    on_plane = np.abs(points[:, axis]) < SYMMETRY_SNAP_MM
    if (points[~on_plane, axis] < 0).any():
        raise MeshGenerationError(f"nodes on the wrong side of the symmetry plane (axis {axis}) before mirroring")
    points[on_plane, axis] = 0.0
    image = np.arange(len(points))
    off = np.flatnonzero(~on_plane)
    image[off] = len(points) + np.arange(len(off))
    reflected = points[off].copy()
    reflected[:, axis] *= -1.0
    # The mirror image of a positive tet is negative: swap two vertices.
    mirrored_tets = image[tets][:, [1, 0, 2, 3]]
    return np.vstack([points, reflected]), np.vstack([tets, mirrored_tets]), np.concatenate([material, material])


def _signed_volumes(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Signed volumes of tetrahedra ``t`` (4, ne) on nodes ``p`` (3, n)."""
    a, b, c, d = (p[:, t[i]] for i in range(4))
    return np.einsum("ij,ij->j", np.cross(b - a, c - a, axis=0), d - a) / 6.0


def _skfem_mesh(
    points: np.ndarray, tets: np.ndarray, material: np.ndarray, g: PhantomGeometry
) -> tuple[skfem.MeshTet, np.ndarray, np.ndarray]:
    """The skfem mesh (unused nodes dropped, sets named) and its surface and support facets."""
    used, t = np.unique(tets, return_inverse=True)
    mesh = skfem.MeshTet(np.ascontiguousarray(points[used].T), np.ascontiguousarray(t.reshape(tets.shape).T))
    surface, support = _boundary_parts(mesh, g)
    mesh = mesh.with_boundaries({"surface": surface, "support": support}).with_subdomains(
        {name: np.flatnonzero(material == i) for i, name in enumerate(MATERIALS)}
    )
    return mesh, surface, support


def _boundary_parts(mesh: skfem.MeshTet, g: PhantomGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Facet indices of the outer skin surface and of the supported part of the base."""
    facets = mesh.boundary_facets()
    xyz = mesh.p[:, mesh.facets[:, facets]]  # (3, 3 vertices, n facets)
    centroid = xyz.mean(axis=1)
    t = g.skin_thickness_mm
    if g.geometry == "cube":
        top = CUBE_SIZE_MM + t
        on_surface = (np.abs(xyz[2] - top) <= FACET_REL_TOL * top).all(axis=0)
        scale = CUBE_SIZE_MM
    else:
        outer = HEMISPHERE_RADIUS_MM + t
        radius = np.linalg.norm(xyz, axis=0)
        on_surface = (np.abs(radius - outer) <= FACET_REL_TOL * outer).all(axis=0)
        on_surface &= centroid[2] > FACET_REL_TOL * outer
        scale = outer
    on_base = (np.abs(xyz[2]) <= FACET_REL_TOL * scale).all(axis=0)
    if g.support_cut_mm is not None:
        keep = centroid[0] < g.support_cut_mm if g.geometry == "cube" else centroid[0] > g.support_cut_mm
        on_base &= keep
    return facets[on_surface], facets[on_base]


def analytic_volumes(g: PhantomGeometry) -> tuple[float, float]:
    """Exact total volume of phantom ``g`` and of its target (mm^3)."""
    t = g.skin_thickness_mm
    if g.geometry == "cube":
        total = CUBE_SIZE_MM**3 + CUBE_SIZE_MM**2 * t
    else:
        total = 2.0 / 3.0 * math.pi * (HEMISPHERE_RADIUS_MM + t) ** 3
    return total, 4.0 / 3.0 * math.pi * g.target_radius_mm**3


def check_phantom_mesh(pm: PhantomMesh) -> None:
    """Check that ``pm`` is fit for a solve; raise :class:`MeshGenerationError` naming the first failure.

    Every element must have positive volume, every material must be present, the total volume must be
    within 1 % and the target's within 3 % of the analytic values, and the surface and support sets must
    not be empty.
    """
    m, g = pm.mesh, pm.geometry
    if pm.material.shape != (m.nelements,):
        raise MeshGenerationError(f"material: shape {pm.material.shape} for {m.nelements} elements")
    if pm.material.size and (pm.material.min() < 0 or pm.material.max() >= len(MATERIALS)):
        raise MeshGenerationError(f"material: indices {np.unique(pm.material)}; allowed 0..{len(MATERIALS) - 1}")
    vol = _signed_volumes(m.p, m.t)
    # Positive beyond round-off: a flat (zero-volume) tetrahedron computes as +-1e-16 of a normal one.
    floor = VOLUME_FLOOR_REL * np.abs(vol).mean() if vol.size else 0.0
    if not np.all(vol > floor):
        bad = np.flatnonzero(~(vol > floor))
        raise MeshGenerationError(
            f"{len(bad)} of {m.nelements} tetrahedra have non-positive volume (smallest {vol.min():.3g} mm^3, "
            f"element {bad[0]})"
        )
    counts = np.bincount(pm.material, minlength=len(MATERIALS))
    missing = [name for name, n in zip(MATERIALS, counts) if n == 0]
    if missing:
        raise MeshGenerationError(f"material: no {', '.join(missing)} elements")
    total, target = analytic_volumes(g)
    for what, got, want, tol in (
        ("total", vol.sum(), total, TOTAL_VOLUME_REL_TOL),
        ("target", vol[pm.material == MATERIALS.index("target")].sum(), target, TARGET_VOLUME_REL_TOL),
    ):
        if abs(got - want) > tol * want:
            raise MeshGenerationError(
                f"{what} volume {got:.6g} mm^3 differs from the analytic {want:.6g} mm^3 by more than {tol:.0%}"
            )
    for name in ("surface_facets", "support_facets"):
        if len(getattr(pm, name)) == 0:
            raise MeshGenerationError(f"{name}: no boundary facets found")


def mesh_summary(pm: PhantomMesh) -> dict[str, Any]:
    """Counts and sizes of a phantom mesh, for logs and result records.

    Returns
    -------
    dict
        ``nodes``, ``elements`` (per material name), ``n_elements``, ``surface_facets``,
        ``support_facets``, ``min_edge_mm``, ``max_edge_mm``, ``min_quality`` (the mean-ratio quality,
        1 for a regular tetrahedron), ``mesh_s``.
    """
    m = pm.mesh
    edges = m.p[:, m.edges[0]] - m.p[:, m.edges[1]]
    length = np.linalg.norm(edges, axis=0)
    return {
        "nodes": int(m.nvertices),
        "elements": {name: int(n) for name, n in zip(MATERIALS, np.bincount(pm.material, minlength=3))},
        "n_elements": int(m.nelements),
        "surface_facets": int(len(pm.surface_facets)),
        "support_facets": int(len(pm.support_facets)),
        "min_edge_mm": float(length.min()),
        "max_edge_mm": float(length.max()),
        "min_quality": float(element_quality(m).min()),
        "mesh_s": float(pm.mesh_s),
    }


def element_quality(mesh: skfem.MeshTet) -> np.ndarray:
    """Mean-ratio quality ``12 (3 V)^(2/3) / sum(edge^2)`` of each tetrahedron, in (0, 1]."""
    p, t = mesh.p, mesh.t
    vol = _signed_volumes(p, t)
    pairs = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    sq = sum(((p[:, t[i]] - p[:, t[j]]) ** 2).sum(axis=0) for i, j in pairs)
    return 12.0 * np.cbrt(3.0 * np.abs(vol)) ** 2 / sq
