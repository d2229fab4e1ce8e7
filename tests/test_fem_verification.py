"""Verification of the FE core against known answers, and the paper's qualitative results.

Runs use a coarse mesh (``COARSE``) to keep the default suite fast; the production-mesh versions are
marked ``slow``.
"""

import math

import numpy as np
import pytest

from fem.model import solve
from fem.params import ModelConfig, PhantomParams

COARSE = 0.7071


def _run(params=None, **config):
    config.setdefault("mesh_refinement", COARSE)
    return solve(params or PhantomParams(), ModelConfig(**config), keep_field=False).result


def _sneddon_ratio(refinement):
    """Frictionless rigid flat punch on a homogeneous block: F = 2 a E delta / (1 - nu^2) (Sneddon 1965)."""
    E_mpa, nu, delta = 0.01, 0.3, 6.0
    p = PhantomParams(skin_modulus_mpa=E_mpa, target_modulus_mpa=E_mpa, gel_modulus_kpa=1e3 * E_mpa, poisson_ratio=nu)
    r = _run(p, friction=0.0, load_steps=2, mesh_refinement=refinement)
    a = p.indentor_radius_mm
    return r, r.force_n / (2.0 * a * E_mpa * delta / (1.0 - nu**2))


def test_sneddon_flat_punch_coarse():
    r, ratio = _sneddon_ratio(COARSE)
    assert abs(ratio - 1.0) < 0.03, ratio
    # The contact zone comes out of the solve: it lies within the punch's disc and covers most of it (on
    # coarse meshes a few interior vertices of the P2/P1 mortar pair stay microns off the face).
    area = r.final.contact_area_mm2
    assert 0.5 * math.pi <= area <= math.pi * (1.0 + 1e-9), area


@pytest.mark.slow
def test_sneddon_flat_punch_production():
    _, ratio = _sneddon_ratio(1.0)
    assert abs(ratio - 1.0) < 0.03, ratio


def test_centred_indentor_moves_the_target_only_along_its_axis():
    f = _run().final
    u, v, w = f.target_displacement_mm
    assert v > 0.1
    assert abs(u) < 1e-9 * v and abs(w) < 1e-9 * v
    cu, cv, cw = f.centroid_displacement_mm
    assert abs(cu) < 1e-9 * cv and abs(cw) < 1e-9 * cv


def test_offset_target_moves_sideways_but_stays_in_the_image_plane():
    f = _run(PhantomParams(offset_mm=5.0)).final
    u, v, w = f.target_displacement_mm
    assert abs(u) > 1e-3 * v
    assert abs(w) < 1e-9 * v


def test_scaling_every_modulus_scales_force_not_displacement():
    base = PhantomParams()
    k = 7.0
    scaled = base.replaced(
        skin_modulus_mpa=k * base.skin_modulus_mpa,
        gel_modulus_kpa=k * base.gel_modulus_kpa,
        target_modulus_mpa=k * base.target_modulus_mpa,
    )
    a, b = _run(base).final, _run(scaled).final
    assert np.allclose(b.target_displacement_mm, a.target_displacement_mm, rtol=1e-7, atol=1e-12)
    assert b.force_n == pytest.approx(k * a.force_n, rel=1e-7)


def test_target_motion_grows_with_indentation():
    r = _run(PhantomParams(geometry="hemisphere"))
    motion = [s.target_motion_mm for s in r.steps]
    force = [s.force_n for s in r.steps]
    assert all(np.diff(motion) > 0) and all(np.diff(force) > 0)
    # On the curved surface the contact zone is not given: it grows as the indentor advances.
    area = [s.contact_area_mm2 for s in r.steps]
    assert all(np.diff(area) >= 0) and area[0] < area[-1]


@pytest.mark.parametrize(
    "low, high",
    [
        (PhantomParams(support="full"), PhantomParams(support="partial")),
        (PhantomParams(geometry="hemisphere"), PhantomParams(geometry="cube")),
        (PhantomParams(skin_modulus_mpa=0.5), PhantomParams(skin_modulus_mpa=5.0)),
        (PhantomParams(skin_thickness_mm=1.0), PhantomParams(skin_thickness_mm=2.0)),
        (PhantomParams(target_depth_mm=25.0), PhantomParams(target_depth_mm=15.0)),
    ],
    ids=["partial-support", "cube-vs-hemisphere", "skin-modulus-0.5-5", "skin-thickness-1-2", "depth-25-15"],
)
def test_paper_qualitative_ordering(low, high):
    assert _run(high).target_motion_mm > _run(low).target_motion_mm
