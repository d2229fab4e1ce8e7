"""The records (PhantomParams, ModelConfig, FEResult): JSON round trip, validation messages, immutability."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

import fem.effects
from fem.params import ModelConfig, PhantomParams
from fem.result import FEResult, StepResult

# --- round trip ----------------------------------------------------------------------------------------

PARAMS = {
    "default": {},
    "hemisphere": {"geometry": "hemisphere"},
    "partial": {"support": "partial", "support_removed_fraction": 0.3},
    "stiff-skin-offset": {"skin_modulus_mpa": 5.0, "skin_thickness_mm": 2.0, "offset_mm": 2.5},
    "shallow-small-target": {"target_depth_mm": 15.0, "target_diameter_mm": 6.0, "target_modulus_mpa": 0.05},
    "hemisphere-offset": {"geometry": "hemisphere", "offset_mm": -5.0, "indentor_diameter_mm": 4.0, "poisson_ratio": 0.45},
}

CONFIGS = {
    "default": {},
    "bonded": {"friction": "bonded"},
    "frictionless-p1": {"friction": 0.0, "element_order": 1},
    "coarse-superlu": {"mesh_refinement": 0.5, "solver": "superlu", "load_steps": 5, "indentation_mm": 4.0},
}


@pytest.mark.parametrize("changes", PARAMS.values(), ids=PARAMS.keys())
def test_params_json_round_trip(changes):
    p = PhantomParams(**changes)
    again = PhantomParams.from_json(p.to_json())
    assert again == p
    assert json.loads(p.to_json())["schema_version"] == 1
    for name, value in changes.items():
        assert getattr(again, name) == value


@pytest.mark.parametrize("changes", CONFIGS.values(), ids=CONFIGS.keys())
def test_config_json_round_trip(changes):
    c = ModelConfig(**changes)
    again = ModelConfig.from_json(c.to_json())
    assert again == c
    for name, value in changes.items():
        assert getattr(again, name) == value


def test_config_round_trip_with_effect():
    c = ModelConfig(effects=[{"name": "rupture", "params": {"threshold_n": 2.0}}, {"name": "contact_friction", "params": {"law": "bonded"}}])
    again = ModelConfig.from_json(c.to_json())
    assert again == c
    assert again.effects[0].name == "rupture"
    assert dict(again.effects[0].params) == {"threshold_n": 2.0}
    assert dict(again.effects[1].params) == {"law": "bonded"}


def _step(i: int) -> StepResult:
    d = 0.5 * i
    return StepResult(
        indentation_mm=d,
        force_n=0.01 * d,
        target_motion_mm=0.1 * d,
        target_motion_3d_mm=0.11 * d,
        target_displacement_mm=(1e-3 * d, 0.1 * d, -2e-4),
        centroid_motion_mm=0.09 * d,
        centroid_displacement_mm=[0.0, 0.09 * d, 0.0],
        contact_nodes=10 + i,
        contact_area_mm2=3.0 + 0.01 * i,
        stick_nodes=i,
    )


RESULTS = {
    "ok-default": dict(params={}, config={}, steps=3, status="ok"),
    "ok-hemisphere-bonded": dict(params=PARAMS["hemisphere-offset"], config=CONFIGS["bonded"], steps=1, status="ok"),
    "failed": dict(params=PARAMS["partial"], config=CONFIGS["coarse-superlu"], steps=0, status="failed"),
}


@pytest.mark.parametrize("case", RESULTS.values(), ids=RESULTS.keys())
def test_result_json_round_trip(case):
    r = FEResult(
        params=PhantomParams(**case["params"]),
        config=ModelConfig(**case["config"]),
        steps=tuple(_step(i) for i in range(1, case["steps"] + 1)),
        dofs=1234,
        elements=567,
        timings_s={"mesh": 0.5, "assembly": 0.25, "solve": 1.0, "total": 1.9},
        contact_iterations=(3, 2, 2)[: case["steps"]],
        status=case["status"],
        failure_reason="" if case["status"] == "ok" else "contact iteration did not converge",
    )
    again = FEResult.from_json(r.to_json())
    assert again == r
    assert again.params == r.params and again.config == r.config
    if r.steps:
        assert again.target_motion_mm == r.steps[-1].target_motion_mm
        assert isinstance(again.steps[0].target_displacement_mm, tuple)
    json.loads(json.dumps(r.summary()))  # the CLI's summary is plain JSON


# --- bounds --------------------------------------------------------------------------------------------

# (record, field, too low, too high, allowed range as printed)
BOUNDS = [
    (PhantomParams, "support_removed_fraction", 0.01, 0.95, "[0.05, 0.9]"),
    (PhantomParams, "skin_thickness_mm", 0.1, 6.0, "[0.3, 5.0]"),
    (PhantomParams, "skin_modulus_mpa", 0.001, 100.0, "[0.005, 50.0]"),
    (PhantomParams, "gel_modulus_kpa", 0.1, 2000.0, "[0.5, 1000.0]"),
    (PhantomParams, "target_modulus_mpa", 0.001, 100.0, "[0.005, 50.0]"),
    (PhantomParams, "target_diameter_mm", 0.5, 25.0, "[1.0, 20.0]"),
    (PhantomParams, "target_depth_mm", 1.0, 90.0, "[2.0, 80.0]"),
    (PhantomParams, "offset_mm", -16.0, 16.0, "[-15.0, 15.0]"),
    (PhantomParams, "entry_mm", -16.0, 16.0, "[-15.0, 15.0]"),
    (PhantomParams, "indentor_diameter_mm", 0.1, 11.0, "[0.5, 10.0]"),
    (PhantomParams, "poisson_ratio", -0.1, 0.5, "[0.0, 0.49]"),
    (ModelConfig, "friction", -0.1, 2.5, "[0.0, 2.0]"),
    (ModelConfig, "mesh_refinement", 0.1, 5.0, "[0.25, 4.0]"),
    (ModelConfig, "load_steps", 0, 1001, "[1, 1000]"),
    (ModelConfig, "indentation_mm", 0.0, 16.0, "(0.0, 15.0]"),
]
BOUND_CASES = [
    pytest.param(record, name, value, span, id=f"{record.__name__}.{name}-{side}")
    for record, name, low, high, span in BOUNDS
    for side, value in (("low", low), ("high", high))
]


@pytest.mark.parametrize("record, name, value, span", BOUND_CASES)
def test_bound_violation_names_field_value_and_range(record, name, value, span):
    with pytest.raises(ValueError) as info:
        record(**{name: value})
    message = str(info.value)
    assert f"{record.__name__}.{name}" in message
    assert f"got {value!r}" in message
    assert span in message


def test_every_numeric_field_has_a_bound_case():
    """A numeric field added to a record must get its bounds tested here too."""
    numeric = {
        (record, f.name)
        for record in (PhantomParams, ModelConfig)
        for f in dataclasses.fields(record)
        if re.search(r"\b(float|int)\b", str(f.type))
    }
    tested = {(record, name) for record, name, *_ in BOUNDS} | {(ModelConfig, "element_order")}
    assert numeric == tested


@pytest.mark.parametrize("value", [0, 3], ids=["zero", "three"])
def test_element_order_names_allowed_values(value):
    with pytest.raises(ValueError, match=r"ModelConfig\.element_order: got %d; allowed: 1 .* or 2" % value):
        ModelConfig(element_order=value)


@pytest.mark.parametrize(
    "record, name, value",
    [
        (PhantomParams, "skin_modulus_mpa", "5"),
        (PhantomParams, "offset_mm", True),
        (ModelConfig, "load_steps", 2.5),
        (ModelConfig, "indentation_mm", None),
    ],
    ids=["string", "bool", "fractional-int", "none"],
)
def test_wrong_type_names_field(record, name, value):
    with pytest.raises(TypeError, match=rf"{record.__name__}\.{name}: got {re.escape(repr(value))}"):
        record(**{name: value})


@pytest.mark.parametrize(
    "record, name, value",
    [
        (PhantomParams, "geometry", "sphere"),
        (PhantomParams, "support", "none"),
        (ModelConfig, "solver", "mumps"),
    ],
    ids=["geometry", "support", "solver"],
)
def test_bad_choice_names_field_and_choices(record, name, value):
    with pytest.raises(ValueError, match=rf"{record.__name__}\.{name}: got '{value}'; allowed: '"):
        record(**{name: value})


def test_bad_friction_word_names_both_forms():
    with pytest.raises(ValueError, match=r"ModelConfig\.friction: got 'sticky'; allowed: a number in \[0, 2\] or 'bonded'"):
        ModelConfig(friction="sticky")


def test_numpy_scalars_are_accepted_and_stored_as_python_numbers():
    p = PhantomParams(skin_modulus_mpa=np.float32(2.0), target_diameter_mm=np.int64(8))
    assert type(p.skin_modulus_mpa) is float and p.skin_modulus_mpa == 2.0
    c = ModelConfig(load_steps=np.int64(5), element_order=np.int64(1))
    assert type(c.load_steps) is int and type(c.element_order) is int


def test_non_finite_number_rejected():
    with pytest.raises(ValueError, match=r"PhantomParams\.gel_modulus_kpa: got nan; expected a finite number"):
        PhantomParams(gel_modulus_kpa=float("nan"))


def test_replaced_validates():
    with pytest.raises(ValueError, match=r"PhantomParams\.skin_modulus_mpa"):
        PhantomParams().replaced(skin_modulus_mpa=100.0)
    assert PhantomParams().replaced(skin_modulus_mpa=5.0).skin_modulus_mpa == 5.0


# --- from_dict: unknown fields, schema version -----------------------------------------------------------


def _result_dict() -> dict:
    r = FEResult(PhantomParams(), ModelConfig(), steps=(_step(1),), timings_s={"total": 1.0})
    return r.to_dict()


RECORD_DICTS = {
    "PhantomParams": (PhantomParams, lambda: PhantomParams().to_dict()),
    "ModelConfig": (ModelConfig, lambda: ModelConfig().to_dict()),
    "FEResult": (FEResult, _result_dict),
}


@pytest.mark.parametrize("record, make", RECORD_DICTS.values(), ids=RECORD_DICTS.keys())
def test_unknown_field_rejected(record, make):
    data = make()
    data["skin_modulus"] = 1.0
    with pytest.raises(ValueError, match=rf"{record.__name__}: unknown field\(s\) skin_modulus; known fields: "):
        record.from_dict(data)


@pytest.mark.parametrize("record, make", RECORD_DICTS.values(), ids=RECORD_DICTS.keys())
def test_wrong_schema_version_rejected(record, make):
    data = make()
    data["schema_version"] = 2
    with pytest.raises(ValueError, match=rf"{record.__name__}\.schema_version: got 2; this version reads schema 1"):
        record.from_dict(data)


def test_from_dict_rejects_non_mapping():
    with pytest.raises(TypeError, match="PhantomParams: expected a JSON object"):
        PhantomParams.from_dict([1, 2])


# --- geometric fit -------------------------------------------------------------------------------------

FIT = {
    # the target (radius 4) must clear the 1.5 mm skin by 0.5 mm: depth >= 6
    "cube-too-shallow": (dict(target_depth_mm=5.0), r"target_depth_mm: got 5\.0.*>= 6 mm"),
    # ... and the cube's back face: depth <= 1.5 + 40 - 4 - 0.5 = 37
    "cube-too-deep": (dict(target_depth_mm=38.0), r"target_depth_mm: got 38\.0.*back face.*<= 37 mm"),
    # a 10 mm target must stay 0.5 mm inside the 40 mm cube: |offset| <= 14.5
    "cube-offset-too-large": (dict(target_diameter_mm=10.0, offset_mm=15.0), r"offset_mm: got 15\.0.*<= 14\.5 mm"),
    "hemisphere-too-shallow": (dict(geometry="hemisphere", target_depth_mm=5.0), r"target_depth_mm: got 5\.0.*>= 6 mm"),
    # far along the axis and high up: outside the 50 mm gel hemisphere
    "hemisphere-target-outside": (
        dict(geometry="hemisphere", target_depth_mm=80.0, offset_mm=15.0),
        r"target_depth_mm: got 80\.0 \(offset_mm 15\.0\).*inside the 50 mm gel hemisphere",
    ),
    # centre 20 - 15 = 5 mm above the base, radius 6 mm: through the base
    "hemisphere-below-base": (
        dict(geometry="hemisphere", target_diameter_mm=12.0, offset_mm=-15.0),
        r"offset_mm: got -15\.0.*clear the base.*>= -13\.5",
    ),
}


@pytest.mark.parametrize("changes, message", FIT.values(), ids=FIT.keys())
def test_target_must_fit(changes, message):
    with pytest.raises(ValueError, match=rf"^PhantomParams\.{message}"):
        PhantomParams(**changes)


def test_fit_limits_are_inclusive():
    PhantomParams(target_depth_mm=6.0)
    PhantomParams(target_depth_mm=37.0)
    PhantomParams(target_diameter_mm=10.0, offset_mm=14.5)


def test_default_target_depth_per_geometry():
    assert PhantomParams().target_depth_mm == 20.0
    assert PhantomParams(geometry="hemisphere").target_depth_mm == 25.0


# --- immutability ----------------------------------------------------------------------------------------

FROZEN = {
    "PhantomParams": (lambda: PhantomParams(), "skin_modulus_mpa"),
    "ModelConfig": (lambda: ModelConfig(), "friction"),
    "StepResult": (lambda: _step(1), "force_n"),
    "FEResult": (lambda: FEResult.from_dict(_result_dict()), "dofs"),
}


@pytest.mark.parametrize("make, name", FROZEN.values(), ids=FROZEN.keys())
def test_records_are_frozen(make, name):
    record = make()
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(record, name, 1.0)


@pytest.mark.parametrize("geometry, where", [("cube", "side faces"), ("hemisphere", "base")])
def test_an_entry_outside_the_skins_usable_area_is_refused(geometry, where):
    """The indentor's rim stays 5 mm inside the skin's usable area (14 mm either way for the 2 mm indentor)."""
    assert PhantomParams(geometry=geometry, entry_mm=14.0).entry_mm == 14.0
    with pytest.raises(ValueError, match=rf"PhantomParams\.entry_mm: got -14\.5; the indentor's rim must stay 5 mm inside "
                                         rf"the skin's usable area \(from the {where}.*\|entry_mm\| must be <= 14 mm"):
        PhantomParams(geometry=geometry, entry_mm=-14.5)
    with pytest.raises(ValueError, match=r"\|entry_mm\| must be <= 13 mm for a 4 mm indentor"):
        PhantomParams(geometry=geometry, entry_mm=13.5, indentor_diameter_mm=4.0)
