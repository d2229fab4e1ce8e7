"""The core's extension points, used by effects declared here as a plug-in would declare them: a change of the
mesh, a preload, an event within the ramp and a per-step output, each against what the core's own path gives."""

from __future__ import annotations

import math
from importlib.metadata import EntryPoint

import numpy as np
import pytest

import fem.effects as effects
from fem.effects import Effect, Parameter, Physics, RampEvent
from fem.effects.gravity import KG_M3_TO_N_MM3, body_force_vector
from fem.mesh import MATERIALS
from fem.model import simulate, solve
from fem.params import ModelConfig, PhantomParams

COARSE = ModelConfig(mesh_refinement=0.5, load_steps=6)


class DissolvedTarget(Effect):
    name = "dissolved_target"
    description = "the target's elements take the gel's material (a change of the mesh before the body is built)"

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        def change(pm, _physics):  # noqa: ANN001, ANN202
            material = pm.material.copy()
            material[material == MATERIALS.index("target")] = MATERIALS.index("gel")
            return type(pm)(pm.mesh, material, pm.surface_facets, pm.support_facets, pm.geometry, pm.mesh_s)

        return physics.add_mesh_change(cls.name, change)


class Weight(Effect):
    name = "weight"
    description = "a body force along -z as a preload"
    parameters = (Parameter(name="density_kg_m3", unit="kg/m^3", description="density", default=1000.0, baseline=0.0,
                            low=0.0, high=5000.0),)

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        w = values["density_kg_m3"] * KG_M3_TO_N_MM3
        return physics.add_preload(cls.name, lambda pm, basis, _p: body_force_vector(basis, (0.0, 0.0, -w)))


class Cap(RampEvent):
    def __init__(self, force_n: float) -> None:
        self.force_n = force_n

    def excess(self, force_n: float, strain: float) -> float:
        return force_n / self.force_n - 1.0

    def outputs(self, at_mm: float, force_n: float, strain) -> dict:  # noqa: ANN001
        return {"cap_at_mm": at_mm, "cap_force_n": force_n}


class ForceCap(Effect):
    name = "force_cap"
    description = "past a force the tissue yields and carries that force (an event within the ramp)"
    parameters = (Parameter(name="force_n", unit="N", description="the force", default=0.2, baseline=math.inf,
                            low=1e-3, high=math.inf),)

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        return physics.add_event(cls.name, Cap(values["force_n"]))


class LargestDisplacement(Effect):
    name = "largest_displacement"
    description = "reports the largest nodal displacement of each load step (a per-step output)"

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        return physics.add_output(cls.name, "largest_displacement_mm",
                                  lambda view: float(np.linalg.norm(view.displacement, axis=1).max()))


class Winkler(Effect):
    name = "winkler"
    description = "the back face free on springs: a boundary term on named facets, under finite strain too"
    parameters = (Parameter(name="stiffness", unit="N/mm^3", description="springs per area", default=1e-3, baseline=math.inf,
                            low=1e-6, high=math.inf),)

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        from skfem import BilinearForm, FacetBasis
        import scipy.sparse as sp

        k = values["stiffness"]

        def term(pm, basis, _p):  # noqa: ANN001, ANN202
            mass = BilinearForm(lambda u, v, w: u * v).assemble(FacetBasis(pm.mesh, basis.elem, facets=pm.support_facets, intorder=4))
            return k * sp.kron(mass, sp.identity(3), format="csr")

        return physics.set(cls.name, support_mode="free").add_stiffness(cls.name, term)


class Overshoot(Cap):
    def after(self, force_n: float) -> float:
        return 2.0 * force_n


class Past(RampEvent):
    def excess(self, force_n: float, strain: float) -> float:
        return 1.0


class BadAfter(Effect):
    name = "bad_after"
    description = "an event whose force after it exceeds the force at it"

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        return physics.add_event(cls.name, Overshoot(0.1))


class Early(Effect):
    name = "early"
    description = "an event that has happened at rest"

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        return physics.add_event(cls.name, Past())


class Clash(Effect):
    name = "clash"
    description = "an output under the key of another effect's preload output"

    @classmethod
    def apply(cls, physics: Physics, values) -> Physics:  # noqa: ANN001
        return physics.add_output(cls.name, "weight_target_displacement_mm", lambda view: 0.0)


@pytest.fixture
def installed(monkeypatch):
    """The effects above discovered through entry points, as an installed plug-in's would be."""
    names = {"dissolved_target": "DissolvedTarget", "weight": "Weight", "force_cap": "ForceCap",
             "largest_displacement": "LargestDisplacement", "winkler": "Winkler", "bad_after": "BadAfter", "early": "Early",
             "clash": "Clash"}
    eps = [EntryPoint(name, f"{__name__}:{target}", effects.ENTRY_POINT_GROUP) for name, target in names.items()]
    monkeypatch.setattr(effects, "entry_points", lambda group: eps if group == effects.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(effects, "_REGISTRY", None)
    yield
    effects._REGISTRY = None


def _motion_force(result):  # noqa: ANN001, ANN202
    return np.array([[s.target_motion_mm, s.force_n] for s in result.steps])


def test_a_mesh_change_that_dissolves_the_target_equals_a_target_of_the_gels_modulus(installed):
    changed = simulate(PhantomParams(), COARSE.replaced(effects=({"name": "dissolved_target"},)))
    soft = simulate(PhantomParams(target_modulus_mpa=0.01), COARSE)  # 10 kPa, the gel's
    stiff = simulate(PhantomParams(), COARSE)
    np.testing.assert_allclose(_motion_force(changed), _motion_force(soft), rtol=1e-9)
    assert not np.allclose(_motion_force(changed), _motion_force(stiff), rtol=1e-3)


@pytest.mark.parametrize("large", [False, True])
def test_a_preload_plugin_is_the_built_in_gravity(installed, large):
    extra = ({"name": "large_deformation"}, {"name": "indentor_edge"}) if large else ()
    config = COARSE.replaced(indentation_mm=3.0) if large else COARSE
    mine = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "weight", "params": {"density_kg_m3": 2000.0}})))
    built_in = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "gravity", "params": {"density_kg_m3": 2000.0}})))
    np.testing.assert_allclose(_motion_force(mine), _motion_force(built_in), rtol=1e-12)
    assert mine.effect_outputs["weight_target_displacement_mm"] == pytest.approx(
        built_in.effect_outputs["gravity_target_displacement_mm"], rel=1e-12)
    if not large:  # linear: the preload's displacement is linear in the load, and the motion does not see it
        half = simulate(PhantomParams(), COARSE.replaced(effects=({"name": "weight"},)))
        assert half.effect_outputs["weight_target_displacement_mm"] == pytest.approx(
            0.5 * np.array(mine.effect_outputs["weight_target_displacement_mm"]), rel=1e-9)
        np.testing.assert_allclose(_motion_force(mine), _motion_force(simulate(PhantomParams(), COARSE)), rtol=1e-9)


@pytest.mark.parametrize("large", [False, True])
def test_an_event_plugin_caps_the_force_where_the_built_in_rupture_at_fraction_one_does(installed, large):
    extra = ({"name": "large_deformation"}, {"name": "indentor_edge"}) if large else ()
    config = COARSE.replaced(indentation_mm=3.0) if large else COARSE
    cap = 0.15
    mine = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "force_cap", "params": {"force_n": cap}})))
    rupture = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "rupture", "params": {
        "threshold_n": cap, "residual_fraction": 1.0}})))
    np.testing.assert_allclose(_motion_force(mine), _motion_force(rupture), rtol=1e-12)
    forces = [s.force_n for s in mine.steps]
    assert max(forces) == pytest.approx(cap, rel=1e-5)
    assert mine.steps[-1].penetration_mm > 0.0
    assert mine.effect_outputs["cap_at_mm"] == pytest.approx(rupture.effect_outputs["rupture_indentation_mm"], rel=1e-12)
    assert mine.effect_outputs["cap_force_n"] == pytest.approx(cap, rel=1e-5)


def test_a_per_step_output_reads_the_steps_field(installed):
    sol = solve(PhantomParams(), COARSE.replaced(effects=({"name": "largest_displacement"},)))
    values = sol.result.effect_outputs["largest_displacement_mm"]
    assert len(values) == COARSE.load_steps
    assert np.all(np.diff(values) > 0)  # the field grows with the indentation
    assert values[-1] == pytest.approx(float(np.linalg.norm(sol.displacement, axis=0).max()), rel=1e-12)
    assert values[-1] == pytest.approx(COARSE.indentation_mm, rel=0.05)  # the skin under the face moves with it


def test_extension_points_refuse_what_is_not_one():
    p = Physics(phantom=PhantomParams(), friction=0.1)
    with pytest.raises(TypeError, match="effect 'x': add_preload takes a callable"):
        p.add_preload("x", 3.0)
    with pytest.raises(TypeError, match="effect .x.: add_event takes a fem.physics.RampEvent"):
        p.add_event("x", object())
    with pytest.raises(ValueError, match="adds a second ramp event"):
        p.add_event("x", Cap(1.0)).add_event("x", Cap(2.0))
    with pytest.raises(TypeError, match="add_output's key 'not a key'"):
        p.add_output("x", "not a key", len)
    with pytest.raises(ValueError, match="output 'k' is already added"):
        p.add_output("x", "k", len).add_output("y", "k", len)
    with pytest.raises(TypeError, match="add_mesh_change takes a callable"):
        p.add_mesh_change("x", None)


@pytest.mark.parametrize("large", [False, True])
def test_a_boundary_term_on_named_facets_is_the_built_in_foundation_under_either_solver(installed, large):
    extra = ({"name": "large_deformation"}, {"name": "indentor_edge"}) if large else ()
    config = COARSE.replaced(indentation_mm=3.0) if large else COARSE
    mine = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "winkler", "params": {"stiffness": 2e-3}})))
    built_in = simulate(PhantomParams(), config.replaced(effects=(*extra, {"name": "support_condition", "params": {
        "mode": "foundation", "stiffness": 2e-3}})))
    np.testing.assert_allclose(_motion_force(mine), _motion_force(built_in), rtol=1e-9)
    bonded = simulate(PhantomParams(), config.replaced(effects=extra))
    assert _motion_force(mine)[-1, 0] > 1.01 * _motion_force(bonded)[-1, 0]  # the springs let the phantom move


@pytest.mark.parametrize("effects, message", [
    (({"name": "bad_after"},), "effect 'bad_after': its event's after(0.1 N) gave 0.2; allowed: a force between 0 and"),
    (({"name": "early"},), "effect 'early': its ramp event has happened before the indentor touches"),
    (({"name": "weight"}, {"name": "clash"}), "effect 'clash': output 'weight_target_displacement_mm' is already one of the run's"),
])
def test_an_extension_that_breaks_the_ramps_rules_is_refused_with_its_name(installed, effects, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        simulate(PhantomParams(), COARSE.replaced(effects=effects))
