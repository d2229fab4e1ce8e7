"""The library of physical effects: the interface, the errors, and each effect's verification.

Every effect has a known-answer test and a test that at its baseline value the result is the baseline
model's. Runs use a coarse mesh (``COARSE``); what needs the production mesh is marked ``slow``.
"""

import json
import math
import re

import numpy as np
import pytest

from fem.effects import describe_effects, registry, resolve_physics
from fem.effects.gravity import KG_M3_TO_N_MM3, body_force_vector
from fem.volumetric import mean_dilatation_operator
from fem.prony import PronyIntegrator
from fem.model import solve
from fem.params import ModelConfig, PhantomParams
from planner.cli import main

COARSE = 0.5
SOFT = dict(load_steps=5, mesh_refinement=COARSE)


def run(params=None, effects=(), keep_field=False, **config):
    config = {**SOFT, **config}
    return solve(params or PhantomParams(), ModelConfig(effects=list(effects), **config), keep_field=keep_field)


def final(params=None, effects=(), **config):
    return run(params, effects, **config).result.final


@pytest.fixture(scope="module")
def baseline():
    return run().result


def same_steps(a, b, rel=1e-9):
    for sa, sb in zip(a.steps, b.steps):
        assert sa.force_n == pytest.approx(sb.force_n, rel=rel)
        assert sa.target_motion_mm == pytest.approx(sb.target_motion_mm, rel=rel)
        assert np.allclose(sa.target_displacement_mm, sb.target_displacement_mm, rtol=rel, atol=1e-12)


# --- the interface ----------------------------------------------------------------------------------------


EXPECTED = {"large_deformation", "near_incompressible", "contact_friction", "support_condition", "rupture",
            "viscoelastic", "interface_slip", "gravity", "indentor_edge"}


def test_every_effect_is_registered_and_described():
    assert EXPECTED <= set(registry())
    for e in describe_effects():
        assert e["description"] and e["revealed_by"]
        for p in e["parameters"]:
            assert {"name", "unit", "description", "default", "baseline"} <= set(p)
            assert ("choices" in p) != ("bounds" in p)


def test_effects_cli_json(capsys):
    assert main(["effects", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    by_name = {e["name"]: e for e in doc["effects"]}
    assert EXPECTED <= set(by_name)
    rupture = {p["name"]: p for p in by_name["rupture"]["parameters"]}
    assert rupture["threshold_n"]["baseline"] == "inf"
    assert rupture["threshold_n"]["bounds"][0] > 0


def test_effects_cli_table(capsys):
    assert main(["effects"]) == 0
    out = capsys.readouterr().out
    for name in EXPECTED:
        assert f"{name}:" in out


BAD = {
    "unknown-name": ([{"name": "damage"}], "unknown effect 'damage'; known effects: contact_friction"),
    "unknown-param": ([{"name": "rupture", "params": {"force": 1.0}}], "unknown parameter 'force'; allowed: threshold_n"),
    "out-of-bounds": ([{"name": "near_incompressible", "params": {"poisson_ratio": 0.6}}], r"poisson_ratio'.*got 0.6.*\[0, 0.4999\]"),
    "bad-choice": ([{"name": "contact_friction", "params": {"law": "sticky"}}], "law'.*'sticky'.*'frictionless', 'coulomb', 'bonded'"),
    "not-a-number": ([{"name": "gravity", "params": {"density_kg_m3": "heavy"}}], "density_kg_m3'.*expected a number"),
    "twice": ([{"name": "gravity"}, {"name": "gravity"}], "'gravity' is given 2 times"),
    "incompatible": ([{"name": "large_deformation"}, {"name": "viscoelastic"}], "'large_deformation' cannot be combined with 'viscoelastic'"),
}


@pytest.mark.parametrize("effects, message", BAD.values(), ids=BAD.keys())
def test_bad_effects_are_named(effects, message):
    with pytest.raises(ValueError, match=message):
        ModelConfig(effects=effects)


def test_conflicts_found_when_resolving():
    with pytest.raises(ValueError, match="friction 0.3 and the 'contact_friction' effect"):
        resolve_physics(PhantomParams(), ModelConfig(friction=0.3, effects=[{"name": "contact_friction"}]))
    with pytest.raises(ValueError, match="'sliding' cannot hold the hemisphere"):
        resolve_physics(PhantomParams(geometry="hemisphere"), ModelConfig(effects=[{"name": "support_condition", "params": {"mode": "sliding"}}]))
    with pytest.raises(ValueError, match="g1 \\+ g2 = 1.4"):
        resolve_physics(PhantomParams(), ModelConfig(effects=[{"name": "viscoelastic", "params": {"g1": 0.7, "g2": 0.7}}]))
    with pytest.raises(ValueError, match="contradicts PhantomParams.support_removed_fraction"):
        resolve_physics(PhantomParams(support="partial", support_removed_fraction=0.3),
                        ModelConfig(effects=[{"name": "support_condition", "params": {"mode": "partial", "removed_fraction": 0.6}}]))


def test_simulate_cli_with_an_effect(capsys):
    code = main(["simulate", "--mesh-refinement", "0.5", "--load-steps", "3", "--effect", "rupture:threshold_n=0.2", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["config"]["effects"] == [{"name": "rupture", "params": {"threshold_n": 0.2}}]
    assert doc["effect_outputs"]["rupture_indentation_mm"] < 6.0


def test_simulate_cli_rejects_a_bad_effect(capsys):
    assert main(["simulate", "--effect", "rupture:threshold_n=-1"]) == 2
    err = capsys.readouterr().err
    assert "threshold_n" in err and "-1" in err


# --- at the baseline value, the baseline model -----------------------------------------------------------


AT_BASELINE = {
    "contact_friction": {"law": "coulomb", "coefficient": 0.1},
    "support_condition": {"mode": "bonded"},
    "near_incompressible": {"poisson_ratio": 0.3},
    "rupture": {"threshold_n": math.inf, "strain_threshold": math.inf},
    "viscoelastic": {"g1": 0.0, "g2": 0.0},
    "interface_slip": {"shear_stiffness": math.inf},
    "gravity": {"density_kg_m3": 0.0},
    "indentor_edge": {"edge_radius_mm": 0.0},
}


@pytest.mark.parametrize("name", AT_BASELINE, ids=AT_BASELINE.keys())
def test_effect_at_its_baseline_value_is_the_baseline_model(name, baseline):
    values = AT_BASELINE[name]
    effect = registry()[name]
    assert effect.is_baseline(effect.resolve(values))
    r = run(effects=[{"name": name, "params": values}]).result
    same_steps(r, baseline, rel=1e-12)


# --- each effect against a known answer ------------------------------------------------------------------


def test_rounded_rim_against_sneddons_axisymmetric_punch():
    """Frictionless, on a homogeneous block: the force at the depth where Sneddon's contact radius is 0.9 R,
    a quarter below the sharp punch's (whose own known answer is tests/test_fem_verification.py's)."""
    from fem.indentor import edge_setback, sneddon_rounded_punch

    E, nu, rho = 0.01, 0.3, 0.5
    p = PhantomParams(skin_modulus_mpa=E, target_modulus_mpa=E, gel_modulus_kpa=1e3 * E, poisson_ratio=nu)
    R = p.indentor_radius_mm
    for radius, rel in ((0.5, 0.02), (0.25, 0.04)):  # measured: -0.5 % and -3.0 % (+2.1 % for 0.5 at refinement 1)
        depth, force = sneddon_rounded_punch(0.9 * R, R, radius, E / (1 - nu**2))
        edge = [{"name": "indentor_edge", "params": {"edge_radius_mm": radius}}]
        r = final(p, edge, friction=0.0, load_steps=2, indentation_mm=depth, mesh_refinement=0.7071)
        assert r.force_n == pytest.approx(force, rel=rel), radius
    assert r.force_n < 0.93 * 2 * R * E / (1 - nu**2) * depth  # the sharp punch's force at that depth (Sneddon: 0.85)
    # the contact zone: past the flat part, short of the rim (Sneddon's a = 0.9 R; the mesh's vertices decide)
    assert math.pi * (R - rho) ** 2 < r.contact_area_mm2 < math.pi * R**2
    rho = 0.5
    assert edge_setback(np.array([0.0, R - rho, R]), R, rho) == pytest.approx([0.0, 0.0, rho])
    assert edge_setback(np.array([0.3, R]), R, 0.0).tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="'edge_radius_mm': got 1.5; allowed: at most the indentor's radius, 1 mm"):
        resolve_physics(p, ModelConfig(effects=[{"name": "indentor_edge", "params": {"edge_radius_mm": 1.5}}]))
    with pytest.raises(ValueError, match="contact_radius_mm: got 0.4"):
        sneddon_rounded_punch(0.4, R, rho, 1.0)


def test_friction_limits_bracket_coulomb():
    laws = {law: final(PhantomParams(offset_mm=4.0), [{"name": "contact_friction", "params": {"law": law}}])
            for law in ("frictionless", "coulomb", "bonded")}
    f = {k: s.force_n for k, s in laws.items()}
    assert f["frictionless"] < f["coulomb"] < f["bonded"]
    m = sorted([laws["frictionless"].target_motion_mm, laws["bonded"].target_motion_mm])
    assert m[0] <= laws["coulomb"].target_motion_mm <= m[1]
    assert laws["bonded"].stick_nodes == laws["bonded"].contact_nodes


def test_support_sliding_moves_the_target_more_than_bonded(baseline):
    sliding = final(effects=[{"name": "support_condition", "params": {"mode": "sliding"}}])
    assert sliding.target_motion_mm > 1.02 * baseline.final.target_motion_mm
    assert sliding.force_n < baseline.final.force_n


def test_support_foundation_tends_to_bonded(baseline):
    soft = final(effects=[{"name": "support_condition", "params": {"mode": "foundation", "stiffness": 1e-4}}])
    stiff = final(effects=[{"name": "support_condition", "params": {"mode": "foundation", "stiffness": 1e4}}])
    b = baseline.final
    assert soft.target_motion_mm > 1.05 * b.target_motion_mm
    assert stiff.target_motion_mm == pytest.approx(b.target_motion_mm, rel=1e-3)
    assert stiff.force_n == pytest.approx(b.force_n, rel=1e-3)


def test_support_partial_is_the_partial_phantom():
    via_effect = run(effects=[{"name": "support_condition", "params": {"mode": "partial", "removed_fraction": 0.5}}]).result
    via_params = run(PhantomParams(support="partial", support_removed_fraction=0.5)).result
    same_steps(via_effect, via_params, rel=1e-12)


def _sneddon(nu, effects):
    """Frictionless flat punch on a homogeneous block: F = 2 a E delta / (1 - nu^2) (Sneddon 1965)."""
    E = 0.01
    p = PhantomParams(skin_modulus_mpa=E, target_modulus_mpa=E, gel_modulus_kpa=1e3 * E)
    s = final(p, effects, friction=0.0, load_steps=2, mesh_refinement=0.7071)
    return s.force_n / (2.0 * p.indentor_radius_mm * E * 6.0 / (1.0 - nu**2))


def test_near_incompressible_flat_punch_matches_sneddon():
    nu = 0.4999
    ratio = _sneddon(nu, [{"name": "near_incompressible", "params": {"poisson_ratio": nu, "scope": "all"}}])
    assert abs(ratio - 1.0) < 0.03, ratio


def _relative_dilatation(nu):
    sol = run(effects=[{"name": "near_incompressible", "params": {"poisson_ratio": nu}}], keep_field=True)
    gel = np.flatnonzero(sol.mesh.material == 1)
    B, vol = mean_dilatation_operator(sol.basis, gel)
    u = sol.displacement.T.ravel()
    div = B @ u
    return float(np.sum(vol * np.abs(div)) / np.sum(vol))


def test_near_incompressible_volume_change_vanishes():
    d3, d45, d4999 = (_relative_dilatation(nu) for nu in (0.3, 0.45, 0.4999))
    assert d4999 < d45 < d3
    assert d4999 < 2e-3 * d3


def test_rupture_drops_the_force_and_stops_the_motion(baseline):
    threshold = 0.47 * baseline.final.force_n
    r = run(effects=[{"name": "rupture", "params": {"threshold_n": threshold, "residual_fraction": 0.5}}], load_steps=10).result
    at = r.effect_outputs["rupture_indentation_mm"]
    forces = [s.force_n for s in r.steps]
    motion = [s.target_motion_mm for s in r.steps]
    before = [s for s in r.steps if s.indentation_mm < at]
    after = [s for s in r.steps if s.indentation_mm > at]
    assert before and after
    assert max(s.force_n for s in before) <= threshold * (1 + 1e-9)
    assert all(s.force_n == pytest.approx(0.5 * threshold, rel=1e-6) for s in after)
    assert max(s.target_motion_mm for s in after) < max(s.target_motion_mm for s in before) + 1e-12
    assert after[-1].penetration_mm > 0 and before[-1].penetration_mm == 0
    # Residual fraction 1: the motion stops growing exactly.
    r1 = run(effects=[{"name": "rupture", "params": {"threshold_n": threshold, "residual_fraction": 1.0}}], load_steps=10).result
    tail = [s.target_motion_mm for s in r1.steps if s.indentation_mm > at]
    assert np.ptp(tail) < 1e-6 * tail[0]
    assert forces[0] > 0 and motion[0] > 0


def test_skin_strain_of_homogeneous_deformations_is_the_closed_form():
    """Uniform fields on the coarse cube's skin: a stretch ``lambda`` along x gives the small strain ``lambda - 1``
    and the Green-Lagrange strain ``(lambda^2 - 1)/2``; a rigid rotation gives no Green-Lagrange strain, where the
    small strain (not objective) reads ``1 - cos`` off the axis."""
    from fem.skin_strain import SkinStrain

    sol = run(keep_field=True, load_steps=1)
    x = sol.basis.doflocs.T  # (n_scalar, 3), mm
    small, green = SkinStrain(sol.basis, sol.mesh.material), SkinStrain(sol.basis, sol.mesh.material, large=True)
    assert small.elements.size == np.count_nonzero(sol.mesh.material == 0) > 0
    stretch = 1.2
    u = np.zeros_like(x)
    u[:, 0] = (stretch - 1.0) * x[:, 0]
    assert np.allclose(small.principal(u), stretch - 1.0, rtol=1e-12)
    assert np.allclose(green.principal(u), 0.5 * (stretch**2 - 1.0), rtol=1e-12)
    angle = 0.3
    c, s_ = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    u = x @ (rotation - np.eye(3)).T
    assert np.abs(green.principal(u)).max() < 1e-12
    assert small.largest(u)[0] == pytest.approx(0.0, abs=1e-12)  # sym(R - I): cos - 1 in the plane, 0 on the axis
    assert np.allclose(small.principal(-u), 1.0 - c, rtol=1e-12)  # and sym(I - R): 1 - cos in the plane
    # Any affine field u = A x: sym(A), and (F^T F - I)/2 of F = I + A, in every skin element.
    A = 0.1 * np.random.default_rng(3).standard_normal((3, 3))
    F = np.eye(3) + A
    assert np.allclose(small.principal(x @ A.T), np.linalg.eigvalsh(0.5 * (A + A.T))[-1], rtol=1e-10)
    assert np.allclose(green.principal(x @ A.T), np.linalg.eigvalsh(0.5 * (F.T @ F - np.eye(3)))[-1], rtol=1e-10)


def test_rupture_at_a_skin_strain_threshold_and_the_first_of_two_thresholds():
    """Linear model, coarse cube: the skin punctures where its largest principal element strain reaches
    ``strain_threshold`` (Brent's method within the step), the cutting force is the residual fraction of the force
    there, and an independent run to that indentation carries the same force and skin strain (the known answer).
    With both thresholds on, the one reached first decides."""
    from fem.skin_strain import SkinStrain

    limit, fraction = 0.1, 0.5  # the coarse cube's skin reaches 0.098 at 2.4 mm and 0.123 at 3 mm (10 steps to 6 mm)
    r = run(effects=[{"name": "rupture", "params": {"threshold_n": math.inf, "strain_threshold": limit, "residual_fraction": fraction}}],
            load_steps=10).result
    out = r.effect_outputs
    at = out["rupture_indentation_mm"]
    assert 2.4 < at < 3.0
    assert out["rupture_skin_strain"] == pytest.approx(limit, rel=1e-6)
    before = [s for s in r.steps if s.indentation_mm < at]
    after = [s for s in r.steps if s.indentation_mm > at]
    assert all(x < limit for x in out["skin_strain"][: len(before)])
    assert all(s.force_n == pytest.approx(fraction * out["rupture_force_n"], rel=1e-6) for s in after)
    assert max(out["skin_strain"][len(before):]) < limit  # the surface relaxed: the skin is strained less
    alone = run(indentation_mm=at, load_steps=1, keep_field=True)
    assert alone.result.final.force_n == pytest.approx(out["rupture_force_n"], rel=1e-6)
    strain = SkinStrain(alone.basis, alone.mesh.material).largest(alone.displacement.T)[0]
    assert strain == pytest.approx(limit, rel=1e-6)
    # Both on: a force threshold below the force at the strain's rupture punctures first, one above does not.
    low = run(effects=[{"name": "rupture", "params": {"threshold_n": 0.2, "strain_threshold": limit}}], load_steps=10).result
    assert low.effect_outputs["rupture_force_n"] == pytest.approx(0.2, rel=1e-6)
    assert low.effect_outputs["rupture_indentation_mm"] < at and low.effect_outputs["rupture_skin_strain"] < limit
    high = run(effects=[{"name": "rupture", "params": {"threshold_n": 0.3, "strain_threshold": limit, "residual_fraction": fraction}}],
               load_steps=10).result
    assert high.effect_outputs["rupture_indentation_mm"] == pytest.approx(at, rel=1e-9)
    same_steps(high, r)
    # Where the strain is: the skin beside the indentor's rim (radius 1 mm).
    where = np.asarray(out["rupture_skin_strain_at_mm"])
    assert where.shape == (3,) and alone.mesh.geometry.radial_distance(where[None])[0] < 2.0
    # A strain threshold given alone switches the force threshold (0.4 N by default) off: at 0.2 the skin's strain
    # comes at about 0.48 N, past that default.
    from fem.effects.rupture import Rupture

    assert Rupture.resolve({"strain_threshold": limit})["threshold_n"] == math.inf
    assert Rupture.resolve({"strain_threshold": limit, "threshold_n": 0.4})["threshold_n"] == 0.4
    assert Rupture.resolve({"strain_threshold": math.inf})["threshold_n"] == 0.4  # no strain threshold: the default's
    late = run(effects=[{"name": "rupture", "params": {"strain_threshold": 0.2}}], load_steps=10).result.effect_outputs
    assert late["rupture_force_n"] > 0.4 and late["rupture_skin_strain"] == pytest.approx(0.2, rel=1e-6)


@pytest.mark.parametrize("effects", [[], [{"name": "large_deformation"}]], ids=["linear", "large_deformation"])
def test_a_strain_threshold_that_gravity_alone_passes_is_refused(effects):
    """The skin already strained past ``strain_threshold`` by its own weight, before the indentor touches it: an
    error that names the parameter, its value and what is allowed, not a rupture at 0 mm."""
    rupture = {"name": "rupture", "params": {"strain_threshold": 1e-4}}
    heavy = {"name": "gravity", "params": {"density_kg_m3": 1000.0}}
    with pytest.raises(ValueError, match=r"parameter 'strain_threshold': got 0.0001, but the skin's largest principal "
                                         r"strain under the preloads \(its own weight\) is already [0-9.e-]+ .*allowed: above"):
        run(effects=[*effects, heavy, rupture], load_steps=2)


def test_prony_integrator_matches_the_closed_form_relaxation():
    """Homogeneous ramp-and-hold: sigma(t) = E_inf e' [t + sum (g_i/g_inf) tau_i (1 - exp(-t/tau_i))]."""
    import scipy.sparse as sp

    E_inf, prony, rate, t_ramp, dt = 2.0, ((0.3, 0.5), (0.2, 4.0)), 0.1, 3.0, 0.01
    integ = PronyIntegrator(sp.csr_matrix([[E_inf]]), prony, dt)
    g_inf = 1 - sum(g for g, _ in prony)
    times = np.arange(1, int(round(5.0 / dt)) + 1) * dt
    got = []
    for t in times:
        integ.advance(np.array([rate * min(t, t_ramp)]))
        got.append(integ.relaxing_force()[0])

    def closed(t):
        s = E_inf * rate * min(t, t_ramp)
        for g, tau in prony:
            Ei = E_inf * g / g_inf
            if t <= t_ramp:
                s += Ei * rate * tau * (1 - math.exp(-t / tau))
            else:
                s += Ei * rate * tau * (math.exp(-(t - t_ramp) / tau) - math.exp(-t / tau))
        return s

    assert np.allclose(got, [closed(t) for t in times], rtol=1e-10)


def test_viscoelastic_limits_are_the_relaxed_and_the_instantaneous_elastic_answers(baseline):
    slow = run(effects=[{"name": "viscoelastic", "params": {"g1": 0.5, "tau1_s": 1.0, "speed_mm_s": 1e-4, "hold_s": 0.0}}]).result
    same_steps(slow, baseline, rel=2e-3)
    fast = run(effects=[{"name": "viscoelastic", "params": {"g1": 0.5, "tau1_s": 1.0, "speed_mm_s": 1e3, "hold_s": 0.0}}]).result
    instantaneous = run(PhantomParams(gel_modulus_kpa=20.0)).result
    same_steps(fast, instantaneous, rel=2e-3)


def test_viscoelastic_time_series_relaxes_during_the_hold():
    r = run(effects=[{"name": "viscoelastic", "params": {"g1": 0.6, "tau1_s": 0.5}}], load_steps=12).result
    times = [s.time_s for s in r.steps]
    assert times[11] == pytest.approx(3.0) and times[-1] == pytest.approx(4.0)
    hold = r.steps[11:]
    forces = [s.force_n for s in hold]
    assert all(b < a for a, b in zip(forces, forces[1:]))  # the force relaxes at constant indentation
    assert all(s.indentation_mm == 6.0 for s in hold)


def test_interface_slip_stiff_interface_is_the_bonded_target(baseline):
    # A very stiff but finite interface goes through the split mesh and the tie: it must give the bonded answer.
    r = run(effects=[{"name": "interface_slip", "params": {"shear_stiffness": 1e3}}]).result
    assert r.final.target_motion_mm == pytest.approx(baseline.final.target_motion_mm, rel=2e-2)
    assert r.final.force_n == pytest.approx(baseline.final.force_n, rel=1e-3)


def test_interface_slip_barely_moves_a_homogeneous_target():
    # A target with the gel's modulus, centred under the indentor: the gel around it deforms as if it were not
    # there, so the interface carries little shear and letting it slide changes the motion by under 5 %.
    homog = PhantomParams(target_modulus_mpa=0.01)
    b = final(homog).target_motion_mm
    s = final(homog, [{"name": "interface_slip", "params": {"shear_stiffness": 1e-5}}]).target_motion_mm
    assert s == pytest.approx(b, rel=0.05)


def test_interface_slip_frees_the_stiff_target_from_the_gels_shear():
    """Under lateral load (a misaligned target) the bonded stiff target is held by the gel below it through
    shear; sliding releases that hold, so the target moves further, sideways most (the issue expected less
    motion: for a target 50x stiffer than the gel, pushed by the gel above, the physics says more)."""
    p = PhantomParams(offset_mm=5.0)
    bonded = final(p)
    sliding = final(p, [{"name": "interface_slip", "params": {"shear_stiffness": 1e-5}}])
    du = abs(sliding.target_displacement_mm[0]) / abs(bonded.target_displacement_mm[0]) - 1.0
    dv = sliding.target_displacement_mm[1] / bonded.target_displacement_mm[1] - 1.0
    assert du > 0.02 and dv > 0.0 and du > dv
    # A soft interface in between: the motion moves monotonically from bonded towards sliding.
    middle = final(p, [{"name": "interface_slip", "params": {"shear_stiffness": 1e-2}}])
    assert bonded.target_displacement_mm[0] < middle.target_displacement_mm[0] < sliding.target_displacement_mm[0]


def test_gravity_cancels_out_of_the_linear_model(baseline):
    r = run(effects=[{"name": "gravity", "params": {"density_kg_m3": 1000.0}}]).result
    same_steps(r, baseline, rel=1e-12)
    sag = r.effect_outputs["gravity_target_displacement_mm"]
    assert sag[1] > 0  # the cube is indented along -z: its weight moves the target along the indentor axis


def test_gravity_load_is_the_weight():
    sol = run(keep_field=True)
    load = body_force_vector(sol.basis, (0.0, 0.0, -1000.0 * KG_M3_TO_N_MM3))
    volume = 40.0**3 + 40.0**2 * 1.5
    assert load[2::3].sum() == pytest.approx(-1000.0 * KG_M3_TO_N_MM3 * volume, rel=1e-3)
    assert abs(load[0::3].sum()) < 1e-15


# --- large deformation ----------------------------------------------------------------------------------


def _neo_hookean_block(lam=0.6, mu=0.4):
    from skfem import Basis, MeshTet

    from fem.assembly import scalar_element
    from fem.hyperelastic import NeoHookean

    mesh = MeshTet.init_tensor(*(np.linspace(0.0, 1.0, 4),) * 3)
    basis = Basis(mesh, scalar_element(2), intorder=2)
    ne = mesh.t.shape[1]
    return NeoHookean(basis, np.full(ne, lam), np.full(ne, mu)), basis


def test_neo_hookean_uniaxial_stretch_matches_the_closed_form():
    from scipy.optimize import brentq

    lam, mu, l1 = 0.6, 0.4, 1.5
    body, basis = _neo_hookean_block(lam, mu)

    def p22(l2):  # lateral stress of F = diag(l1, l2, l2); zero for uniaxial stress
        J = l1 * l2 * l2
        return mu * (l2 - 1 / l2) + lam * math.log(J) / l2

    l2 = brentq(p22, 0.3, 1.0)
    J = l1 * l2 * l2
    P11 = mu * (l1 - 1 / l1) + lam * math.log(J) / l1
    x = basis.doflocs
    u = np.column_stack([(l1 - 1) * x[0], (l2 - 1) * x[1], (l2 - 1) * x[2]])
    f = body.internal_force(u).reshape(-1, 3)
    interior = np.flatnonzero(np.all((x > 1e-9) & (x < 1 - 1e-9), axis=0))
    assert np.abs(f[interior]).max() < 1e-10  # a homogeneous deformation is in equilibrium
    right = np.flatnonzero(np.isclose(x[0], 1.0))
    assert f[right, 0].sum() == pytest.approx(P11 * 1.0, rel=1e-10)  # reference area 1
    lateral = np.flatnonzero(np.isclose(x[1], 1.0))
    assert abs(f[lateral, 1].sum()) < 1e-10


def test_neo_hookean_tangent_is_the_derivative_of_the_internal_force():
    body, basis = _neo_hookean_block()
    rng = np.random.default_rng(3)
    u = 0.01 * rng.standard_normal((basis.N, 3))
    du = rng.standard_normal((basis.N, 3))
    K, f = body.tangent(u)
    h = 1e-6
    fd = (body.internal_force(u + h * du) - body.internal_force(u - h * du)) / (2 * h)
    assert np.allclose(K @ du.ravel(), fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())
    assert np.allclose(f, body.internal_force(u))
    assert abs(K - K.T).max() < 1e-12 * abs(K).max()


def test_large_deformation_small_indentation_is_the_linear_model():
    lin = final(indentation_mm=0.1, load_steps=2)
    nl = final(effects=[{"name": "large_deformation"}], indentation_mm=0.1, load_steps=2)
    assert nl.target_motion_mm == pytest.approx(lin.target_motion_mm, rel=5e-3)
    assert nl.force_n == pytest.approx(lin.force_n, rel=5e-3)


def test_large_deformation_accounts_for_its_time():
    """The run reports where its Newton solve's time went (``timings_s["newton_<part>"]``, what
    ``scripts/bench_fem.py --iteration`` reads): every part spent, together within the Newton solve's own time, and
    one substitution per iteration that does not end its step (so, with no step cut, no gravity preload and no
    rupture, the iterations less one per load step)."""
    import fem.newton as ld

    r = run(effects=[{"name": "large_deformation"}], indentation_mm=2.0, load_steps=4).result
    parts = {part: r.timings_s[f"newton_{part}"] for part in ld.TIME_PARTS}
    assert all(seconds > 0 for seconds in parts.values()), parts
    assert sum(parts.values()) <= r.timings_s["newton"]
    assert r.effect_outputs["step_cuts"] == 0
    assert r.effect_outputs["substitutions"] == r.effect_outputs["newton_iterations"] - 4


def test_newton_tolerance_moves_motion_and_force_by_less_than_2e5(monkeypatch):
    """The large deformation's convergence test (``TOLERANCE``) against a solve a thousand times tighter, on the
    coarse cube with the rounded rim, 10 steps to 6 mm: motion and force agree to 2e-5 at every step (a quarter
    of the production mesh's discretisation error, 5e-4, would be 1.25e-4), with no contact solve accepted short
    of its own tolerance in either."""
    import fem.newton as ld

    effects = [{"name": "large_deformation"}, {"name": "indentor_edge"}]
    runs = {}
    for tol in (ld.TOLERANCE, 1e-3 * ld.TOLERANCE):
        monkeypatch.setattr(ld, "TOLERANCE", tol)
        runs[tol] = run(effects=effects, indentation_mm=6.0, load_steps=10).result
    loose, tight = runs.values()
    assert loose.effect_outputs["contact_accepts"] == tight.effect_outputs["contact_accepts"] == 0
    assert tight.effect_outputs["newton_iterations"] > loose.effect_outputs["newton_iterations"]  # tighter costs
    for a, b in zip(loose.steps, tight.steps, strict=True):
        assert a.target_motion_mm == pytest.approx(b.target_motion_mm, rel=2e-5)
        assert a.force_n == pytest.approx(b.force_n, rel=2e-5)


def test_the_predictor_saves_iterations_and_moves_motion_and_force_by_less_than_2e5(monkeypatch):
    """Each load step started from the last increment's extrapolation (``PREDICTOR``) against started from the
    converged state, on the coarse cube with the rounded rim, 20 steps to 6 mm: fewer Newton iterations and no more
    factorisations (here 132 iterations and 3 factorisations against 156 and 9; with the sharp rim 130 and 5
    against 121 and 9, fewer factorisations for more iterations: where a step's iteration slows, and so when the
    tangent is refactorised, moves with its start; runs/reports/bench_fem_effects.txt for the production mesh), the
    same motion and force to 2e-5 at every step (the Newton tolerance's measured effect)."""
    import fem.newton as ld

    runs = {}
    for predictor in (False, True):
        monkeypatch.setattr(ld, "PREDICTOR", predictor)
        runs[predictor] = run(effects=[{"name": "large_deformation"}, {"name": "indentor_edge"}], indentation_mm=6.0,
                              load_steps=20).result
    plain, predicted = runs.values()
    assert predicted.effect_outputs["newton_iterations"] < plain.effect_outputs["newton_iterations"]
    assert predicted.effect_outputs["tangent_factorizations"] <= plain.effect_outputs["tangent_factorizations"]
    assert predicted.effect_outputs["predictor_rejections"] == 0
    for a, b in zip(plain.steps, predicted.steps, strict=True):
        assert a.target_motion_mm == pytest.approx(b.target_motion_mm, rel=2e-5)
        assert a.force_n == pytest.approx(b.force_n, rel=2e-5)


def test_a_predictor_that_inverts_an_element_is_dropped_for_the_converged_state(monkeypatch):
    """A predicted start where an element is inverted (here every step's extrapolation stretched 200-fold) is
    counted and the step starts from the converged state instead: the run is the one without the predictor."""
    import fem.newton as ld

    effects = [{"name": "large_deformation"}]
    monkeypatch.setattr(ld, "PREDICTOR", False)
    plain = run(effects=effects, indentation_mm=1.0, load_steps=4).result
    monkeypatch.setattr(ld, "PREDICTOR", True)
    step = ld.Newton.step

    def far(self, q, *args, guess=None, **kwargs):  # noqa: ANN001, ANN202
        return step(self, q, *args, guess=None if guess is None else q + 200.0 * (guess - q), **kwargs)

    monkeypatch.setattr(ld.Newton, "step", far)
    dropped = run(effects=effects, indentation_mm=1.0, load_steps=4).result
    assert dropped.effect_outputs["predictor_rejections"] == 3  # every step but the first has a prediction
    assert [s.target_motion_mm for s in dropped.steps] == [s.target_motion_mm for s in plain.steps]
    assert [s.force_n for s in dropped.steps] == [s.force_n for s in plain.steps]


def test_no_predictor_after_a_step_that_had_to_be_cut(monkeypatch):
    """A step whose first solve fails is cut; the step after it starts from the converged state (the cut step's
    increment is no path to extrapolate), and the one after that from a prediction again."""
    import fem.newton as ld
    from fem.errors import SolverError

    step, advance, guesses, failed = ld.Newton.step, ld.Newton.advance, {}, []

    def fail_once(self, q, f_ext, problem_of, delta, *args, fresh=False, **kwargs):  # noqa: ANN001, ANN202
        if delta == pytest.approx(1.0) and not fresh and not failed:  # load step 2 of 4 to 2 mm
            failed.append(delta)
            raise SolverError("made to fail")
        return step(self, q, f_ext, problem_of, delta, *args, fresh=fresh, **kwargs)

    def record(self, q, f_ext, problem_of, start, delta, previous, where, w_ref, cuts=0, guess=None):  # noqa: ANN001, ANN202
        if cuts == 0:
            guesses[round(delta, 9)] = guess
        return advance(self, q, f_ext, problem_of, start, delta, previous, where, w_ref, cuts, guess)

    monkeypatch.setattr(ld.Newton, "step", fail_once)
    monkeypatch.setattr(ld.Newton, "advance", record)
    r = run(effects=[{"name": "large_deformation"}], indentation_mm=2.0, load_steps=4).result
    assert failed and r.effect_outputs["step_cuts"] == 1
    assert guesses[0.5] is None and guesses[1.0] is not None  # the first step has no increment to extrapolate
    assert guesses[1.5] is None  # the step after the cut one starts from the converged state
    assert guesses[2.0] is not None


def test_the_rounded_face_first_touches_where_the_skin_comes_nearest():
    """The indentation's zero: on the hemisphere the face meets the curved skin at the sharp rim first; rounded,
    it touches later and the depth counts from there (the zone's weighted gaps from its nearest vertex)."""
    from skfem import Basis, ElementTetP2

    from fem.contact_zone import contact_zone
    from fem.indentor import edge_setback
    from fem.mesh import mesh_phantom

    pm = mesh_phantom(PhantomParams(geometry="hemisphere"), COARSE)
    basis = Basis(pm.mesh, ElementTetP2())
    g, x = pm.geometry, pm.mesh.p.T
    for rho in (0.25, 0.5):
        zone = contact_zone(pm, basis, 2, 6.0, rho)
        xv = x[zone.vertices]
        gap = g.initial_gap(xv) + edge_setback(g.radial_distance(xv), g.indentor_radius_mm, rho)
        assert gap.min() > 0.2  # the coarse zone's nearest vertex is a rim vertex, set back by the fillet
        assert zone.gap0.min() < 0.25 * gap.min()  # counted from where the face first touches


def test_large_deformation_meets_the_rounded_rim_as_the_linear_model_does():
    edge = [{"name": "indentor_edge", "params": {"edge_radius_mm": 0.5}}]
    lin, lin_sharp = final(effects=edge, indentation_mm=0.1, load_steps=2), final(indentation_mm=0.1, load_steps=2)
    nl = final(effects=[{"name": "large_deformation"}, *edge], indentation_mm=0.1, load_steps=2)
    assert lin.force_n < 0.95 * lin_sharp.force_n  # the rim set back: less force at the same depth
    assert nl.force_n == pytest.approx(lin.force_n, rel=5e-3)
    assert nl.target_motion_mm == pytest.approx(lin.target_motion_mm, rel=5e-3)


LD_FRICTIONLESS = [{"name": "large_deformation"}, {"name": "contact_friction", "params": {"law": "frictionless"}}]


def test_large_deformation_with_rupture_releases_to_its_own_state_at_the_cutting_force():
    """Under large deformation the skin ruptures at the threshold and the surface relaxes to the face position
    where the tissue carries the cutting force. Frictionless, the body's state depends on the face position alone
    (hyperelastic, no friction history), so both are large-deformation runs to those positions."""
    threshold, fraction = 0.35, 0.5
    r = run(effects=[*LD_FRICTIONLESS, {"name": "rupture", "params": {"threshold_n": threshold, "residual_fraction": fraction}}],
            load_steps=10).result
    at = r.effect_outputs["rupture_indentation_mm"]
    before = [s for s in r.steps if s.indentation_mm < at]
    after = [s for s in r.steps if s.indentation_mm > at]
    assert before and after and after[0].indentation_mm - at < 0.6  # within the step that passed the threshold
    assert all(s.force_n == pytest.approx(fraction * threshold, rel=1e-4) for s in after)
    assert after[0].target_motion_mm < before[-1].target_motion_mm  # the motion falls at the puncture
    assert after[-1].penetration_mm == pytest.approx(after[0].penetration_mm + after[-1].indentation_mm - after[0].indentation_mm)
    # The known answers: large-deformation runs to the rupture's face position and to the released one.
    assert final(effects=LD_FRICTIONLESS, indentation_mm=at, load_steps=5).force_n == pytest.approx(threshold, rel=1e-4)
    released = after[-1]
    face = released.indentation_mm - released.penetration_mm
    assert 0.0 < face < before[-1].indentation_mm
    alone = final(effects=LD_FRICTIONLESS, indentation_mm=face, load_steps=5)
    assert released.force_n == pytest.approx(alone.force_n, rel=2e-5)
    assert released.target_motion_mm == pytest.approx(alone.target_motion_mm, rel=2e-5)
    # At the threshold's baseline value (infinite) the run is large deformation's alone.
    inf = run(effects=[*LD_FRICTIONLESS, {"name": "rupture", "params": {"threshold_n": math.inf}}], load_steps=3).result
    assert "rupture_indentation_mm" not in inf.effect_outputs
    same_steps(inf, run(effects=LD_FRICTIONLESS, load_steps=3).result, rel=0)


def test_large_deformation_ruptures_at_a_skin_strain_threshold():
    """Under large deformation (frictionless, coarse cube) the skin punctures where its largest Green-Lagrange
    element strain reaches ``strain_threshold``, and relaxes to the residual fraction of the force there; the known
    answer is the large-deformation run to the rupture's face position, which carries that force and that strain."""
    from fem.skin_strain import SkinStrain

    limit, fraction = 0.2, 0.5  # the coarse cube's skin reaches 0.17 at 3 mm and 0.22 at 3.6 mm (10 steps to 6 mm)
    r = run(effects=[*LD_FRICTIONLESS, {"name": "rupture", "params": {"threshold_n": math.inf, "strain_threshold": limit,
                                                                      "residual_fraction": fraction}}], load_steps=10).result
    out = r.effect_outputs
    at = out["rupture_indentation_mm"]
    assert 3.0 < at < 3.6
    assert out["rupture_skin_strain"] == pytest.approx(limit, rel=1e-4)
    after = [s for s in r.steps if s.indentation_mm > at]
    assert all(s.force_n == pytest.approx(fraction * out["rupture_force_n"], rel=1e-4) for s in after)
    alone = solve(PhantomParams(), ModelConfig(effects=LD_FRICTIONLESS, indentation_mm=at, load_steps=6, mesh_refinement=COARSE))
    assert alone.result.final.force_n == pytest.approx(out["rupture_force_n"], rel=1e-4)
    strain = SkinStrain(alone.basis, alone.mesh.material, large=True).largest(alone.displacement.T)[0]
    assert strain == pytest.approx(limit, rel=1e-4)


def test_large_deformation_ruptures_in_its_first_step_with_friction_and_holds_at_fraction_one():
    """Coulomb friction (the default), the threshold passed in the first load step (no converged contact state
    before it): the rupture lies inside it, at the threshold; with residual fraction 1 the surface stays there."""
    threshold = 0.03  # the coarse cube carries about 0.058 N at the first of 10 steps (0.6 mm)
    for fraction in (0.5, 1.0):
        r = run(effects=[{"name": "large_deformation"}, {"name": "rupture", "params": {"threshold_n": threshold, "residual_fraction": fraction}}],
                load_steps=10).result
        at = r.effect_outputs["rupture_indentation_mm"]
        assert 0.0 < at < r.steps[0].indentation_mm
        assert all(s.force_n == pytest.approx(fraction * threshold, rel=1e-4) for s in r.steps)
        faces = [s.indentation_mm - s.penetration_mm for s in r.steps]
        assert np.ptp(faces) < 1e-12 and (faces[0] == pytest.approx(at) if fraction == 1.0 else faces[0] < at)


def test_large_deformation_newton_failure_is_reported(monkeypatch):
    import fem.newton as ld
    from fem.errors import SolverError

    monkeypatch.setattr(ld, "MAX_ITERATIONS", 2)
    monkeypatch.setattr(ld, "MAX_CUTS", 1)
    with pytest.raises(
        SolverError,
        match=r"did not converge at load step 1/2 \(3 mm\), substep to 1.5 mm in 2 iterations; residual history .*Hint.*"
        r"\(after 1 step cut, to a step of 1.5 mm\)",
    ):
        run(effects=[{"name": "large_deformation"}], load_steps=2)


def test_extreme_stretches_of_a_homogeneous_deformation_are_its_singular_values():
    material, basis = _neo_hookean_block()
    G = np.array([[1.3, 0.2, 0.0], [0.0, 0.8, 0.1], [0.05, 0.0, 1.1]])
    x = material.extremes(basis.doflocs.T @ (G - np.eye(3)).T)
    sv = np.linalg.svd(G, compute_uv=False)
    assert x["stretch_min"][0] == pytest.approx(sv.min(), rel=1e-10)
    assert x["stretch_max"][0] == pytest.approx(sv.max(), rel=1e-10)
    assert x["j_min"][0] == pytest.approx(np.linalg.det(G), rel=1e-10)
    # Non-uniform: u = (0.5 x^2, -0.3 y^2, 0) stretches x most at the largest x (1 + x) and shortens y most at the
    # largest y (1 - 0.6 y); the element found is the one holding that quadrature point.
    X = basis.doflocs.T
    x = material.extremes(np.stack([0.5 * X[:, 0] ** 2, -0.3 * X[:, 1] ** 2, 0.0 * X[:, 2]], axis=1))
    qx = np.asarray(basis.mapping.F(basis.X))  # (3, ne, nq) quadrature points
    assert x["stretch_max"][0] == pytest.approx(1 + qx[0].max(), rel=1e-6)
    assert x["stretch_min"][0] == pytest.approx(1 - 0.6 * qx[1].max(), rel=1e-6)
    assert x["stretch_max"][2] in np.flatnonzero(np.isclose(qx[0], qx[0].max()).any(axis=1))
    assert x["stretch_max"][1][0] > 0.5 and x["stretch_min"][1][1] > 0.5


def test_a_stall_is_progress_that_stopped():
    from fem.newton import STALL_ITERATIONS, stalled

    n = STALL_ITERATIONS
    falling = [1e-9] + [10.0 ** -k for k in range(1, 2 * n)]  # starts converged: the new indentation raises it
    assert not any(stalled(falling[:k]) for k in range(1, len(falling) + 1))
    flat = [1e-9, 1e-2, 1e-3] + [2e-3] * n
    assert stalled(flat) and not stalled(flat[:-1])
    cycling = [1e-9, 1e-1, 1e-3] + [5e-3, 1e-3] * (n // 2)
    assert stalled(cycling)


def test_a_failed_run_keeps_its_converged_steps(monkeypatch):
    import fem.newton as ld
    from fem.errors import SolverError

    step, calls = ld.Newton.step, []

    def fails_from_the_third(self, *args, **kwargs):
        calls.append(args[3])
        if len(calls) >= 3:
            raise SolverError("forced failure")
        return step(self, *args, **kwargs)

    monkeypatch.setattr(ld, "MAX_CUTS", 0)
    monkeypatch.setattr(ld.Newton, "step", fails_from_the_third)
    with pytest.raises(SolverError, match="forced failure") as info:
        run(effects=[{"name": "large_deformation"}], load_steps=3)
    partial = info.value.partial
    assert [s.indentation_mm for s in partial.steps] == [2.0, 4.0]
    # The message says where the last converged state strained most (stretches below and above 1, in a material).
    found = re.search(r"At the last converged step \(4 mm\) the principal stretches span ([0-9.]+) \(at \(.*\) mm, "
                      r"(skin|gel|target), ([0-9.]+) R from the indentor's axis\) to ([0-9.]+) .*J down to ([0-9.]+)", str(info.value))
    assert found, str(info.value)
    assert float(found[1]) < 1 < float(found[4]) and 0 < float(found[5]) < 1.5 and float(found[3]) >= 0
    # ... and whether the most crushed element was distorted at rest (a mesh defect) or crushed by the deformation.
    shape = re.search(r"J down to [0-9.]+ \(at \(.*\) mm, (skin|gel|target), [0-9.]+ R from the indentor's axis, in an element "
                      r"(well shaped|distorted|of ordinary shape) at rest: mean-ratio quality ([0-9.]+), the \1's "
                      r"median ([0-9.]+)\)", str(info.value))
    assert shape, str(info.value)
    assert 0 < float(shape[3]) <= 1 and 0 < float(shape[4]) <= 1
    if shape[3] != shape[4]:  # (equal to the digits shown, either side of the median)
        assert (shape[2] == "well shaped") == (float(shape[3]) > float(shape[4]))
    assert partial.value_at(3.0) > 0 and math.isnan(partial.value_at(5.0))


def test_a_failed_load_step_is_cut_and_retried(monkeypatch):
    import fem.newton as ld
    from fem.errors import SolverError

    effects = [{"name": "large_deformation"}]
    # 2 mm in two steps: the plain run needs no cut (at 6 mm, 3-mm steps on the coarse mesh, the kept tangent's
    # first attempt at the second step fails and is cut by itself).
    plain = run(effects=effects, load_steps=2, indentation_mm=2.0).result
    step, calls = ld.Newton.step, []

    def fails_once(self, *args, **kwargs):
        calls.append(args[3])  # delta
        if len(calls) == 2:  # the second load step's first attempt
            raise SolverError("forced failure")
        return step(self, *args, **kwargs)

    monkeypatch.setattr(ld.Newton, "step", fails_once)
    cut = run(effects=effects, load_steps=2, indentation_mm=2.0).result
    assert calls == [1.0, 2.0, 1.5, 2.0]
    assert cut.effect_outputs["step_cuts"] == 1 and plain.effect_outputs["step_cuts"] == 0
    assert len(cut.steps) == 2
    assert cut.final.target_motion_mm == pytest.approx(plain.final.target_motion_mm, rel=2e-3)
    assert cut.final.force_n == pytest.approx(plain.final.force_n, rel=2e-3)


def test_gravity_matters_with_large_deformation():
    ld = [{"name": "large_deformation"}]
    plain = final(effects=ld, load_steps=4)
    heavy = run(effects=[*ld, {"name": "gravity", "params": {"density_kg_m3": 1000.0}}], load_steps=4).result
    assert heavy.effect_outputs["gravity_target_displacement_mm"][1] > 0
    assert heavy.final.target_motion_mm != pytest.approx(plain.target_motion_mm, rel=1e-6)


def test_closed_form_determinant_and_inverse_are_lapacks():
    from fem.hyperelastic import det_cof

    F = np.eye(3) + 0.4 * np.random.default_rng(5).standard_normal((50, 4, 3, 3))
    J, cof = det_cof(F.reshape(-1, 9).T.copy())  # the components, each a contiguous row
    J, Finv = J.reshape(50, 4), (cof / J).T.reshape(F.shape).swapaxes(-1, -2)  # cof = J F^-T
    assert np.allclose(J, np.linalg.det(F), rtol=1e-12, atol=1e-14)
    assert np.allclose(Finv, np.linalg.inv(F), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("support", [{"mode": "bonded"}, {"mode": "foundation", "stiffness": 0.02}])
def test_block_reduction_is_the_reduced_matrix_with_the_springs(support):
    """The large-deformation tangent goes from element blocks straight to the reduced matrix; on a random
    tangent that gather equals reducing the full matrix and adding the foundation's springs."""
    from fem.body import build_body
    from fem.hyperelastic import NeoHookean, element_lame
    from fem.mesh import mesh_phantom

    config = ModelConfig(effects=[{"name": "large_deformation"}, {"name": "support_condition", "params": support}], **SOFT)
    physics = resolve_physics(PhantomParams(), config)
    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    body = build_body(pm, physics, config.element_order)
    material = NeoHookean(body.basis, *element_lame(pm, physics))
    u = 1e-3 * np.random.default_rng(6).standard_normal((body.basis.N, 3))
    blocks, _ = material.tangent_blocks(u)
    fast = body.block_reduction(material.pattern).matrix(blocks)
    slow = body.reduce_matrix(material.pattern.matrix(blocks)) + body.springs
    assert (support["mode"] == "foundation") == bool(body.springs.nnz)
    assert abs(fast - slow).max() <= 1e-12 * abs(slow).max()
    assert fast.has_canonical_format
    import dataclasses

    import scipy.sparse as sp

    far = sp.csr_matrix(([1.0, 1.0], ([0, body.n - 1], [body.n - 1, 0])), shape=(body.n, body.n))  # no element couples them
    with pytest.raises(ValueError, match="springs lie outside the stiffness's pattern"):
        dataclasses.replace(body, springs=(body.springs + far).tocsr()).block_reduction(material.pattern)


@pytest.mark.parametrize("support", [{"mode": "bonded"}, {"mode": "foundation", "stiffness": 0.02}])
def test_a_body_without_its_stiffness_reduces_as_the_full_one(support):
    """The large deformation's body skips the linear stiffness it never uses; its basis, reduction, springs
    and probes are the full body's, and what needs the linear stiffness is refused."""
    from fem.body import build_body
    from fem.mesh import mesh_phantom
    from fem.model import tracked_points

    config = ModelConfig(effects=[{"name": "large_deformation"}, {"name": "support_condition", "params": support}], **SOFT)
    physics = resolve_physics(PhantomParams(), config)
    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    full = build_body(pm, physics, config.element_order)
    bare = build_body(pm, physics, config.element_order, stiffness=False)
    assert bare.K is None and full.K is not None
    assert bare.n == full.n == full.K.shape[0]
    assert bare.basis.N == full.basis.N and np.array_equal(bare.free, full.free)
    assert np.allclose(bare.basis.dx, full.basis.dx, rtol=1e-14, atol=0.0)
    assert (bare.springs != full.springs).nnz == 0 and (support["mode"] == "foundation") == bool(bare.springs.nnz)
    points = tracked_points(pm)
    assert abs(bare.probe_matrix(points) - full.probe_matrix(points)).max() == 0.0
    for effect, field in (({"name": "viscoelastic", "params": {"g1": 0.5}}, "prony"),
                          ({"name": "interface_slip", "params": {"shear_stiffness": 1e-5}}, "interface_shear_stiffness"),
                          ({"name": "near_incompressible", "params": {"poisson_ratio": 0.49}}, "gel_poisson_ratio")):
        linear = resolve_physics(PhantomParams(), ModelConfig(effects=[effect], **SOFT))
        with pytest.raises(ValueError, match=rf"stiffness=False\): physics has {field}=.*allowed: none of"):
            build_body(pm, linear, config.element_order, stiffness=False)


def test_rim_intrusion_measures_the_skin_drawn_in_under_the_face():
    """A radial contraction by a fraction ``c`` towards the indentor's axis brings the ring of surface nodes
    beside the rim inside the indentor's radius; with the face ``h`` below the flat top they are inside the
    indentor by ``min(R - r (1 - c), h)``, and not at all when the face has not passed the top."""
    from fem.body import build_body
    from fem.contact_zone import contact_zone
    from fem.contact_zone import RimIntrusion
    from fem.mesh import mesh_phantom

    config = ModelConfig(effects=[{"name": "large_deformation"}], **SOFT)
    physics = resolve_physics(PhantomParams(), config)
    pm = mesh_phantom(physics.phantom, config.mesh_refinement)
    body = build_body(pm, physics, config.element_order)
    zone = contact_zone(pm, body.basis, config.element_order, config.indentation_mm)
    g, c = pm.geometry, 0.3
    X = body.basis.doflocs.T
    radial = (X - g.axis_origin) - np.outer((X - g.axis_origin) @ g.axis, g.axis)
    u = -c * radial
    meter = RimIntrusion(pm, body.basis, zone)
    top = meter.outside[np.isclose(g.initial_gap(X[meter.outside]), 0.0)]
    r0 = g.radial_distance(X[top])
    # The face 10 mm down: the side wall's term decides; the zone's nodes (the centre would give R) are left out.
    expected = float(np.max(g.indentor_radius_mm - r0 * (1 - c)))
    assert 0.05 < expected < 0.5 * g.indentor_radius_mm  # the test bites: ring nodes well inside, not the zone's
    assert meter.depth(u, 10.0) == pytest.approx(expected, rel=1e-9)
    assert meter.depth(u, 0.02) == pytest.approx(min(expected, 0.02), rel=1e-9)  # the face's term decides
    assert meter.depth(u, 0.0) == 0.0
    assert meter.depth(np.zeros_like(u), 0.2) == 0.0
    # A rounded rim stands back by its setback at the ring's new radius: less of the ring is inside it.
    from fem.indentor import edge_setback

    rounded = RimIntrusion(pm, body.basis, contact_zone(pm, body.basis, config.element_order, config.indentation_mm, 0.5), 0.5)
    R, r1 = g.indentor_radius_mm, r0 * (1 - c)
    expected_rounded = float(np.max(np.minimum(R - r1, 0.3 - edge_setback(r1, R, 0.5))))
    assert rounded.depth(u, 0.3) == pytest.approx(expected_rounded, rel=1e-9)
    assert 0 < expected_rounded < meter.depth(u, 0.3)
