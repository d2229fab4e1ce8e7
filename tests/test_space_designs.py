"""The parameter space and the designs: Table I, mappings, validation messages, design contracts, JSON."""

from __future__ import annotations

import dataclasses
import doctest
import importlib
import itertools
import json

import numpy as np
import pytest
from scipy.spatial.distance import pdist
from scipy.stats import qmc

from fem.params import ModelConfig, PhantomParams
from sampling.designs import DESIGNS, Design, lhs_design, make_design, oat_design, random_design, saltelli_design, sobol_design
from sampling.space import SPACES, Dimension, ParameterSpace, table_i

CASES = {"cube-full": ("cube", "full"), "cube-partial": ("cube", "partial"), "hemisphere": ("hemisphere", "full")}


@pytest.mark.parametrize("name", ["sampling.space", "sampling.designs", "sampling.sobol"])
def test_doctests(name):
    flags = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
    failures, _ = doctest.testmod(importlib.import_module(name), optionflags=flags)
    assert failures == 0


# --- Table I -------------------------------------------------------------------------------------------


def test_table_i_bounds_and_scales():
    space = SPACES["table1"]()
    got = {dim.name: (dim.low, dim.high, dim.scale) for dim in space.dimensions}
    assert got == {
        "skin_thickness_mm": (1.0, 2.0, "linear"),
        "skin_modulus_mpa": (0.05, 5.0, "log"),
        "target_modulus_mpa": (0.05, 5.0, "log"),
        "target_diameter_mm": (6.0, 10.0, "linear"),
        "target_depth_mm": (15.0, 25.0, "linear"),
        "offset_mm": (0.0, 5.0, "linear"),
    }
    note = space.dimensions[space.names.index("target_diameter_mm")].note
    assert "0.6 mm, 1.0 mm" in note and "typo" in note and "8.0 mm" in note
    assert "typo" in space.describe()


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_table_i_base_inside_and_corners_valid(case):
    space = table_i(*case)
    assert (space.base.geometry, space.base.support) == case
    assert space.base.target_depth_mm == 20.0
    for dim in space.dimensions:
        assert dim.low <= space.base_value(dim.name) <= dim.high
    corners = np.array(list(itertools.product([0.0, 1.0], repeat=space.d)))
    points = space.points(space.from_unit(corners))  # every corner of the box is a valid phantom
    assert len(points) == 2**space.d


# --- mappings ------------------------------------------------------------------------------------------


def test_log_uniform_median_is_geometric_mean():
    dim = Dimension("skin_modulus_mpa", 0.05, 5.0, "log")
    x = dim.from_unit(np.random.default_rng(0).random(20_000))
    assert np.median(x) == pytest.approx(np.sqrt(0.05 * 5.0), rel=0.05)
    assert np.mean(x < 0.5) == pytest.approx(0.5, abs=0.02)  # one decade each side of 0.5 MPa
    assert x.min() >= 0.05 and x.max() <= 5.0


def test_unit_round_trip_and_endpoints():
    space = table_i()
    unit = np.random.default_rng(1).random((50, space.d))
    np.testing.assert_allclose(space.to_unit(space.from_unit(unit)), unit, atol=1e-10)
    ends = space.from_unit(np.array([[0.0] * space.d, [1.0] * space.d]))
    assert ends.tolist() == [[d.low for d in space.dimensions], [d.high for d in space.dimensions]]


# --- validation messages -------------------------------------------------------------------------------

BAD_DIMENSIONS = {
    "inverted": (("target_depth_mm", 25.0, 15.0), r"'target_depth_mm'.*low=25.0.*high=15.0"),
    "equal": (("target_depth_mm", 20.0, 20.0), r"'target_depth_mm'.*low=20.0.*high=20.0"),
    "unknown-field": (("skin_colour", 0.0, 1.0), r"'skin_colour'.*skin_modulus_mpa.*config\.friction"),
    "string-field": (("geometry", 0.0, 1.0), r"'geometry'"),
    "config-without-prefix": (("friction", 0.0, 1.0), r"'friction'"),
    "log-nonpositive": (("offset_mm", 0.0, 5.0, "log"), r"'offset_mm'.*log"),
    "bad-scale": (("offset_mm", 0.0, 5.0, "sqrt"), r"scale.*'sqrt'.*'linear', 'log'"),
    "infinite": (("offset_mm", 0.0, float("inf")), r"offset_mm.*high.*finite"),
}


@pytest.mark.parametrize("args, message", BAD_DIMENSIONS.values(), ids=BAD_DIMENSIONS.keys())
def test_bad_dimension_is_named(args, message):
    with pytest.raises(ValueError, match=message):
        Dimension(*args)


def test_accepted_dimension_names():
    for name in ("gel_modulus_kpa", "poisson_ratio", "config.friction", "config.indentation_mm", "effect.visco.tau_s"):
        Dimension(name, 0.1, 0.2)


def test_space_validation():
    dim = Dimension("offset_mm", 0.0, 5.0)
    with pytest.raises(ValueError, match="at least one"):
        ParameterSpace(())
    with pytest.raises(ValueError, match="repeated.*offset_mm"):
        ParameterSpace((dim, dim))


@pytest.mark.parametrize("shape", [(4, 5), (4, 7), (6,), (2, 3, 6)], ids=str)
def test_wrong_shape_names_expected_shape(shape):
    space = table_i()
    for method in (space.from_unit, space.to_unit, space.points):
        with pytest.raises(ValueError, match=r"expected \(n, d\) = \(n, 6\).*skin_thickness_mm.*offset_mm"):
            method(np.full(shape, 0.5))


def test_invalid_row_names_its_index():
    space = table_i().with_dimension(Dimension("target_depth_mm", 2.0, 25.0))
    values = space.from_unit(np.full((3, space.d), 0.5))
    values[2, space.names.index("target_depth_mm")] = 2.0  # the target would cut through the skin
    with pytest.raises(ValueError, match=r"^row 2 .*target_depth_mm"):
        space.points(values)


def test_points_apply_values_to_records():
    space = table_i("cube", "partial").with_dimension(Dimension("config.friction", 0.0, 0.3))
    values = space.from_unit(np.random.default_rng(2).random((5, space.d)))
    points = space.points(values)
    for row, (phantom, config) in zip(values, points):
        assert isinstance(phantom, PhantomParams) and isinstance(config, ModelConfig)
        assert phantom.support == "partial" and phantom.gel_modulus_kpa == space.base.gel_modulus_kpa
        got = [getattr(phantom, n) for n in space.names[:-1]] + [config.friction]
        np.testing.assert_array_equal(got, row)


def test_with_dimension_adds_or_replaces():
    space = table_i()
    wider = space.with_dimension(Dimension("offset_mm", -5.0, 5.0))
    assert wider.names == space.names and wider.dimensions[-1].low == -5.0 and space.dimensions[-1].low == 0.0
    more = space.with_dimension(Dimension("gel_modulus_kpa", 5.0, 20.0, "log"))
    assert more.d == space.d + 1 and more.names[-1] == "gel_modulus_kpa"


def test_with_config_keeps_dimensions():
    space = table_i()
    coarse = space.with_config(ModelConfig(mesh_refinement=0.5))
    assert coarse.dimensions == space.dimensions and coarse.config.mesh_refinement == 0.5
    assert space.config.mesh_refinement == 1.0


def test_values_are_rounded_to_significant_digits():
    dim = Dimension("skin_modulus_mpa", 0.05, 5.0, "log")
    assert dim.from_unit(dim.to_unit(0.5)) == 0.5  # exp(log(...)) alone gives 0.49999999999999994
    x = dim.from_unit(np.random.default_rng(3).random(100))
    assert all(float(f"{v:.12g}") == v for v in x)


def test_salib_problem_is_the_unit_cube():
    problem = table_i().salib_problem()
    assert problem["num_vars"] == 6 and problem["bounds"] == [[0.0, 1.0]] * 6
    assert problem["names"][1] == "skin_modulus_mpa"


def test_space_json_round_trip():
    space = table_i("hemisphere").with_dimension(Dimension("config.friction", 0.0, 0.3, note="Coulomb"))
    again = ParameterSpace.from_dict(json.loads(json.dumps(space.to_dict())))
    assert again == space and again.to_dict()["schema_version"] == 1
    with pytest.raises(ValueError, match="schema_version"):
        ParameterSpace.from_dict({**space.to_dict(), "schema_version": 2})


# --- designs -------------------------------------------------------------------------------------------

SEEDED = {
    "sobol": (lambda s, seed: sobol_design(s, 16, seed), 16),
    "sobol-not-power-of-2": (lambda s, seed: sobol_design(s, 10, seed), 10),
    "lhs": (lambda s, seed: lhs_design(s, 12, seed, candidates=8), 12),
    "random": (lambda s, seed: random_design(s, 12, seed), 12),
    "saltelli": (lambda s, seed: saltelli_design(s, 8, seed), 8 * (6 + 2)),
    "saltelli-second-order": (lambda s, seed: saltelli_design(s, 8, seed, second_order=True), 8 * (2 * 6 + 2)),
}


@pytest.mark.parametrize("build, rows", SEEDED.values(), ids=SEEDED.keys())
def test_design_shape_and_seeds(build, rows):
    space = table_i()
    a, b, c = build(space, 11), build(space, 11), build(space, 12)
    assert a.unit.shape == (rows, space.d) and a.n == rows and a.values.shape == (rows, space.d)
    assert np.all((a.unit >= 0) & (a.unit <= 1))
    assert a == b and np.array_equal(a.unit, b.unit)
    assert not np.array_equal(a.unit, c.unit)
    with pytest.raises(ValueError):
        a.unit[0, 0] = 0.5  # read-only


def test_lhs_is_stratified_and_maximin():
    n, seed = 20, 5
    space = table_i()
    design = lhs_design(space, n, seed)
    bins = np.floor(design.unit * n).astype(int)
    for column in bins.T:
        assert sorted(column) == list(range(n))
    plain = qmc.LatinHypercube(space.d, rng=seed).random(n)
    assert pdist(design.unit).min() >= pdist(plain).min()
    assert design.options["min_distance"] == pytest.approx(pdist(design.unit).min())


def test_random_design_is_not_stratified():
    # Independent uniform points: a 20-point sample leaves some of its 20 bins empty in some dimension (a Latin
    # hypercube never does), and its values are those of the seeded generator.
    n, seed = 20, 5
    design = random_design(table_i(), n, seed)
    bins = np.floor(design.unit * n).astype(int)
    assert any(len(set(column)) < n for column in bins.T)
    assert np.array_equal(design.unit, np.random.default_rng(seed).random((n, table_i().d)))


def test_saltelli_needs_power_of_2():
    with pytest.raises(ValueError, match=r"n: got 12; expected a power of 2 \(e.g. 8 or 16\)"):
        saltelli_design(table_i(), 12, 0)


def test_oat_varies_one_dimension_at_a_time():
    space = table_i()
    design = oat_design(space, n_per_dim=5)
    varies = design.options["varies"]
    assert varies[0] is None and len(varies) == design.n
    base = np.array([space.base_value(n) for n in space.names])
    assert design.points()[0] == (space.base, space.config)  # the base comes back exactly
    for row, name in zip(design.values[1:], varies[1:]):
        changed = np.flatnonzero(row != base)
        assert [space.names[j] for j in changed] == [name]
    # every base value of Table I lies on the 5-point grid, so each sweep has 4 rows besides the base
    assert design.n == 1 + space.d * 4
    sweep = sorted(design.values[[v == "skin_modulus_mpa" for v in varies], 1].tolist() + [0.5])
    np.testing.assert_allclose(sweep, np.geomspace(0.05, 5.0, 5))
    assert len(design.points()) == design.n


def test_oat_base_outside_range_is_named():
    space = table_i().with_dimension(Dimension("gel_modulus_kpa", 20.0, 40.0))
    with pytest.raises(ValueError, match=r"'gel_modulus_kpa' is 10.0, outside its range \[20, 40\]"):
        oat_design(space)


def test_make_design_errors():
    space = table_i()
    with pytest.raises(ValueError, match=r"'latin'.*sobol, lhs, random, saltelli, oat"):
        make_design("latin", space, 8, 0)
    for n in (0, -4, 2.5, True):
        with pytest.raises(ValueError, match=r"n: got .*positive integer"):
            make_design("sobol", space, n, 0)
    assert set(DESIGNS) == {"sobol", "lhs", "random", "saltelli", "oat"}
    assert make_design("oat", space, 3).options["n_per_dim"] == 3


def test_design_rejects_wrong_shape_and_values():
    space = table_i()
    with pytest.raises(ValueError, match=r"shape \(4, 5\).*\(n >= 1, 6\).*skin_thickness_mm"):
        Design("lhs", space, np.zeros((4, 5)))
    unit = np.full((2, 6), 0.5)
    unit[1, 3] = 1.5
    with pytest.raises(ValueError, match="1 entries outside the unit cube"):
        Design("lhs", space, unit)


@pytest.mark.parametrize("name, n", [("sobol", 8), ("lhs", 5), ("random", 5), ("saltelli", 4), ("oat", 3)])
def test_design_json_round_trip(name, n):
    space = table_i("cube", "partial")
    design = make_design(name, space, n, seed=3, **({"candidates": 4} if name == "lhs" else {}))
    again = Design.from_dict(json.loads(json.dumps(design.to_dict())))
    assert again == design
    assert again.points() == design.points()
    assert dataclasses.replace(again, seed=4) != design


@pytest.mark.parametrize("text, fragment", [
    ("offset_mm", "expected NAME=LOW:HIGH"),
    ("colour=1:2", "neither a dimension of the space .* nor a numeric field to add"),
    ("offset_mm=a:b", "must be numbers"),
    ("offset_mm=3:1", "inverted or empty"),
])
def test_range_override_errors_name_what_is_wrong(text, fragment):
    from sampling.cli import parse_range

    with pytest.raises(ValueError, match=fragment):
        parse_range(text, table_i())


def test_range_override_keeps_the_scale_and_changes_the_bounds():
    from sampling.cli import parse_range

    space = table_i()
    dim = parse_range("offset_mm=-5:0", space)
    assert (dim.low, dim.high, dim.scale) == (-5.0, 0.0, "linear")
    assert parse_range("skin_modulus_mpa=0.1:1", space).scale == "log"


def test_range_adds_a_dimension_for_another_field():
    """``entry_mm`` and ``config.friction`` are not Table I dimensions; --range adds them, linear, and the design's
    points carry them into the phantom and the model configuration."""
    from sampling.cli import parse_range
    from sampling.designs import make_design

    space = table_i("cube", "partial")
    for text in ("entry_mm=-10:10", "config.friction=0:1.2"):
        space = space.with_dimension(parse_range(text, space))
    assert space.names[-2:] == ("entry_mm", "config.friction")
    points = make_design("sobol", space, 8, 3).points()
    entries = [p.entry_mm for p, _ in points]
    frictions = [c.friction for _, c in points]
    assert min(entries) < -2 and max(entries) > 2 and all(-10 <= e <= 10 for e in entries)
    assert all(0 <= f <= 1.2 for f in frictions) and len(set(frictions)) == 8
