"""Tests of fem.mesh: conforming, exactly symmetric phantom meshes with the right volumes and boundary sets."""

from __future__ import annotations

import dataclasses
import doctest
import functools
import math
from concurrent.futures import ThreadPoolExecutor

import gmsh
import numpy as np
import pytest
import skfem
from scipy.spatial import cKDTree

import fem.mesh
from fem.errors import MeshGenerationError
from fem.mesh import MATERIALS, PhantomMesh, analytic_volumes, check_phantom_mesh, mesh_phantom, mesh_summary
from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM, PhantomParams

COARSE = 0.8

CASES = {
    "cube": dict(),
    "cube-offset": dict(offset_mm=6.0),
    "cube-partial": dict(support="partial", support_removed_fraction=0.3),
    "hemisphere": dict(geometry="hemisphere"),
    "hemisphere-partial": dict(geometry="hemisphere", support="partial", support_removed_fraction=0.4),
}
SYMMETRY_PLANES = {  # coordinate axes whose mirror plane maps the mesh onto itself
    "cube": (0, 1),
    "cube-offset": (1,),
    "cube-partial": (1,),
    "hemisphere": (1,),
    "hemisphere-partial": (1,),
}


@functools.cache
def _mesh(case: str) -> PhantomMesh:
    return mesh_phantom(PhantomParams(**CASES[case]), refinement=COARSE)


def _volumes(pm: PhantomMesh) -> np.ndarray:
    return fem.mesh._signed_volumes(pm.mesh.p, pm.mesh.t)


def _facet_areas(pm: PhantomMesh, facets: np.ndarray) -> np.ndarray:
    a, b, c = (pm.mesh.p[:, pm.mesh.facets[i, facets]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a, axis=0), axis=0)


def _disc_area_beyond(radius: float, cut: float) -> float:
    """Area of the part ``x > cut`` of a disc of ``radius`` centred at the origin."""
    s = cut / radius
    return radius**2 * (math.acos(s) - s * math.sqrt(1.0 - s * s))


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_elements_positive_and_materials_valid(case):
    pm = _mesh(case)
    assert _volumes(pm).min() > 0
    assert pm.material.dtype == np.int8
    assert pm.material.shape == (pm.mesh.nelements,)
    assert set(np.unique(pm.material)) == set(range(len(MATERIALS)))
    assert isinstance(pm.mesh, skfem.MeshTet)
    assert pm.mesh_s > 0


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_volumes_per_material_match_analytic(case):
    pm = _mesh(case)
    vol = _volumes(pm)
    t = pm.geometry.skin_thickness_mm
    total, target = analytic_volumes(pm.geometry)
    if pm.geometry.geometry == "cube":
        skin = CUBE_SIZE_MM**2 * t
        assert vol.sum() == pytest.approx(total, rel=1e-9)  # planar faces: exact
    else:
        skin = 2.0 / 3.0 * math.pi * ((HEMISPHERE_RADIUS_MM + t) ** 3 - HEMISPHERE_RADIUS_MM**3)
        assert vol.sum() == pytest.approx(total, rel=0.01)
    per = np.bincount(pm.material, weights=vol)
    assert per[MATERIALS.index("skin")] == pytest.approx(skin, rel=0.02)
    assert per[MATERIALS.index("target")] == pytest.approx(target, rel=0.03)
    assert per[MATERIALS.index("gel")] == pytest.approx(total - skin - target, rel=0.01)


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_mesh_is_exactly_mirror_symmetric(case):
    pm = _mesh(case)
    p = pm.mesh.p.T
    tree = cKDTree(p)
    tets = {tuple(sorted(e)): m for e, m in zip(pm.mesh.t.T, pm.material)}
    for axis in SYMMETRY_PLANES[case]:
        reflected = p.copy()
        reflected[:, axis] *= -1.0
        dist, image = tree.query(reflected)
        assert dist.max() == 0.0, f"node set not symmetric about axis {axis}"
        for e, m in zip(pm.mesh.t.T, pm.material):
            assert tets[tuple(sorted(image[e]))] == m
    if case == "cube-offset":  # the offset target breaks the x-symmetry
        reflected = p * np.array([-1.0, 1.0, 1.0])
        assert tree.query(reflected)[0].max() > 1e-3


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_surface_facets_cover_the_outer_skin(case):
    pm = _mesh(case)
    g = pm.geometry
    xyz = pm.mesh.p[:, pm.mesh.facets[:, pm.surface_facets]]
    area = _facet_areas(pm, pm.surface_facets).sum()
    if g.geometry == "cube":
        assert np.all(xyz[2] == CUBE_SIZE_MM + g.skin_thickness_mm)
        assert area == pytest.approx(CUBE_SIZE_MM**2, rel=1e-9)
    else:
        outer = HEMISPHERE_RADIUS_MM + g.skin_thickness_mm
        assert np.abs(np.linalg.norm(xyz, axis=0) - outer).max() < 1e-6 * outer
        assert area == pytest.approx(2.0 * math.pi * outer**2, rel=0.01)
    assert set(pm.surface_facets) <= set(pm.mesh.boundary_facets())
    np.testing.assert_array_equal(pm.mesh.boundaries["surface"], pm.surface_facets)


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_support_facets_on_the_supported_side(case):
    pm = _mesh(case)
    g = pm.geometry
    xyz = pm.mesh.p[:, pm.mesh.facets[:, pm.support_facets]]
    assert np.all(xyz[2] == 0.0)
    area = _facet_areas(pm, pm.support_facets).sum()
    radius = HEMISPHERE_RADIUS_MM + g.skin_thickness_mm
    removed = CASES[case].get("support_removed_fraction", 0.0)
    if g.support_cut_mm is None:
        full = CUBE_SIZE_MM**2 if g.geometry == "cube" else math.pi * radius**2
        assert area == pytest.approx(full, rel=0.01)
        return
    cut = g.support_cut_mm
    base = np.setdiff1d(pm.mesh.boundary_facets(), pm.support_facets)
    freed = pm.mesh.p[:, pm.mesh.facets[:, base]]
    freed = freed[:, :, np.all(freed[2] == 0.0, axis=0)]
    if g.geometry == "cube":
        # No facet straddles the cut: supported vertices at x <= cut, freed ones at x >= cut.
        assert xyz[0].max() <= cut + 1e-9 and freed[0].min() >= cut - 1e-9
        assert area / CUBE_SIZE_MM**2 == pytest.approx(1.0 - removed, abs=0.02)
    else:
        assert xyz[0].min() >= cut - 1e-9 and freed[0].max() <= cut + 1e-9
        # The removed fraction is of the gel disc (r = 50); the skin ring on the base counts as well.
        assert area == pytest.approx(_disc_area_beyond(radius, cut), rel=0.03)
        assert area / (math.pi * radius**2) == pytest.approx(1.0 - removed, abs=0.03)
    np.testing.assert_array_equal(pm.mesh.boundaries["support"], pm.support_facets)


@pytest.mark.parametrize("case", ["cube", "cube-offset", "hemisphere"], ids=["cube", "cube-offset", "hemisphere"])
def test_rim_circle_is_resolved_on_the_outer_surface(case):
    pm = _mesh(case)
    g = pm.geometry
    nodes = np.unique(pm.mesh.facets[:, pm.surface_facets])
    points = pm.mesh.p[:, nodes].T
    on_rim = np.abs(g.radial_distance(points) - g.indentor_radius_mm) < 1e-6
    assert on_rim.sum() >= 8
    # The rim nodes go all the way round the axis.
    rel = points[on_rim] - g.axis_origin
    angles = np.sort(np.arctan2(rel @ g.out_of_plane, rel @ g.lateral))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2.0 * math.pi]))
    assert gaps.max() < 0.5 * math.pi


@pytest.mark.parametrize(
    "corruption, message",
    [("inverted", "non-positive volume"), ("no target", "no target elements"), ("hole", "total volume")],
    ids=["inverted-element", "missing-material", "wrong-volume"],
)
def test_check_rejects_a_broken_mesh(corruption, message):
    pm = _mesh("cube")
    p, t, material = pm.mesh.p, pm.mesh.t.copy(), pm.material.copy()
    if corruption == "inverted":
        t[[0, 1], 5] = t[[1, 0], 5]
    elif corruption == "no target":
        material[material == MATERIALS.index("target")] = MATERIALS.index("gel")
    else:  # drop the gel elements below z = 5 mm
        keep = p[2, t].mean(axis=0) > 5.0
        t, material = np.ascontiguousarray(t[:, keep]), material[keep]
    broken = dataclasses.replace(pm, mesh=skfem.MeshTet(p, t), material=material)
    with pytest.raises(MeshGenerationError, match=message):
        check_phantom_mesh(broken)


def test_check_accepts_a_good_mesh():
    check_phantom_mesh(_mesh("cube"))


@pytest.mark.parametrize("refinement", [0.0, -1.0, float("nan"), True], ids=["zero", "negative", "nan", "bool"])
def test_refinement_must_be_a_positive_number(refinement):
    with pytest.raises(ValueError, match="refinement"):
        mesh_phantom(PhantomParams(), refinement=refinement)


def test_refinement_scales_the_mesh_and_meshing_repeats_identically():
    params = PhantomParams()
    coarse = mesh_phantom(params, refinement=0.3)
    again = mesh_phantom(params, refinement=0.3)
    assert _mesh("cube").mesh.nelements > coarse.mesh.nelements
    np.testing.assert_array_equal(coarse.mesh.p, again.mesh.p)
    np.testing.assert_array_equal(coarse.mesh.t, again.mesh.t)


def test_meshing_works_outside_the_main_thread():
    with ThreadPoolExecutor(max_workers=1) as pool:
        pm = pool.submit(mesh_phantom, PhantomParams(), 0.3).result()
    assert pm.mesh.nelements > 0


def test_mesh_summary_counts():
    pm = _mesh("cube")
    s = mesh_summary(pm)
    assert s["nodes"] == pm.mesh.nvertices
    assert sum(s["elements"].values()) == s["n_elements"] == pm.mesh.nelements
    assert set(s["elements"]) == set(MATERIALS)
    assert 0 < s["min_edge_mm"] < s["max_edge_mm"]
    assert 0 < s["min_quality"] <= 1


def test_doctests():
    assert doctest.testmod(fem.mesh).failed == 0


def test_meshing_leaves_a_callers_gmsh_session_alone():
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("callers-model")
        pm = mesh_phantom(PhantomParams(), refinement=0.3)
        assert gmsh.isInitialized()
        assert "callers-model" in gmsh.model.list()
        assert pm.mesh.nelements > 0
    finally:
        gmsh.finalize()


def test_partial_support_mesh_is_refined_along_the_cut_line():
    """The support ends on a line of the back face (a stress singularity): elements there are small."""
    from fem.geometry import phantom_geometry

    p = PhantomParams(support="partial")
    pm = mesh_phantom(p, 1.0)
    c = phantom_geometry(p).support_cut_mm
    mesh = pm.mesh
    centres = mesh.p[:, mesh.t].mean(axis=1)
    edges = np.linalg.norm(mesh.p[:, mesh.t[0]] - mesh.p[:, mesh.t[1]], axis=0)
    near = (np.abs(centres[0] - c) < 1.5) & (centres[2] < 1.5)
    far = (np.abs(centres[0] - c) > 15.0) & (centres[2] < 3.0)
    assert near.sum() > 50 and np.median(edges[near]) < 1.5 < 3.0 < np.median(edges[far])


def test_model_version_moves_only_for_the_phantoms_a_change_touched():
    from fem.params import ModelConfig
    from fem.result import CHANGES, MODEL_VERSION, model_version_of
    from sampling.store import run_key

    assert MODEL_VERSION in CHANGES and model_version_of(PhantomParams(support="partial")) == MODEL_VERSION
    assert model_version_of(PhantomParams()) == "fem-1.0"  # full-support meshes unchanged since fem-1.0
    partial = PhantomParams(support="partial")
    assert run_key(partial, ModelConfig()) != run_key(partial, ModelConfig(), model_version="fem-1.0")
    assert run_key(PhantomParams(), ModelConfig()) == run_key(PhantomParams(), ModelConfig(), model_version="fem-1.0")
