"""Sobol indices through our own space -> design -> analysis path, checked on the Ishigami function."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sampling.designs import make_design
from sampling.sobol import ISHIGAMI_ANALYTIC, ishigami, ishigami_indices, sobol_indices
from sampling.space import Dimension, ParameterSpace, table_i

# A test-only space: three linear dimensions on existing fields, mapped affinely onto [-pi, pi]^3 below.
SPACE = ParameterSpace(
    (
        Dimension("skin_thickness_mm", 1.0, 2.0),
        Dimension("target_depth_mm", 15.0, 25.0),
        Dimension("poisson_ratio", 0.1, 0.4),
    )
)


def _to_ishigami_box(values: np.ndarray) -> np.ndarray:
    low = np.array([d.low for d in SPACE.dimensions])
    high = np.array([d.high for d in SPACE.dimensions])
    return (values - low) / (high - low) * 2.0 * math.pi - math.pi


def test_ishigami_analytic_values():
    s1, st = ISHIGAMI_ANALYTIC["S1"], ISHIGAMI_ANALYTIC["ST"]
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=5e-5)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=5e-5)
    assert ishigami_indices(a=7.0, b=0.0)["ST"][2] == 0.0


@pytest.fixture(scope="module")
def ishigami_result():
    design = make_design("saltelli", SPACE, 2**12, seed=20240)
    y = ishigami(_to_ishigami_box(design.values))
    return design, sobol_indices(design, y, n_resamples=1000, seed=7)


def test_ishigami_indices_within_intervals(ishigami_result):
    design, si = ishigami_result
    assert list(si.index) == list(SPACE.names) and list(si.columns) == ["S1", "S1_conf", "ST", "ST_conf"]
    assert design.n == 2**12 * (3 + 2) and si.attrs["N"] == 2**12
    for key in ("S1", "ST"):
        error = np.abs(si[key].to_numpy() - np.array(ISHIGAMI_ANALYTIC[key]))
        allowed = np.maximum(si[f"{key}_conf"].to_numpy(), 0.02)
        assert np.all(error <= allowed), (key, error, allowed)


def test_ishigami_ranking(ishigami_result):
    _, si = ishigami_result
    names = SPACE.names
    assert list(si["ST"].sort_values(ascending=False).index) == [names[0], names[1], names[2]]
    assert list(si["S1"].sort_values(ascending=False).index) == [names[1], names[0], names[2]]


def test_second_order_interaction():
    design = make_design("saltelli", SPACE, 2**10, seed=1, second_order=True)
    si = sobol_indices(design, ishigami(_to_ishigami_box(design.values)), n_resamples=100, seed=1)
    s2 = si.attrs["S2"]
    v13 = ISHIGAMI_ANALYTIC["ST"][2]  # x3 acts only through its interaction with x1
    assert s2.loc["skin_thickness_mm", "poisson_ratio"] == pytest.approx(v13, abs=0.1)
    assert abs(s2.loc["skin_thickness_mm", "target_depth_mm"]) < 0.1


def test_bootstrap_seed_is_reproducible_even_zero():
    design = make_design("saltelli", SPACE, 2**6, seed=0)
    y = ishigami(_to_ishigami_box(design.values))
    a, b = (sobol_indices(design, y, n_resamples=50, seed=0) for _ in range(2))
    assert a.equals(b)


def test_bad_outputs_are_named():
    design = make_design("saltelli", SPACE, 2**4, seed=0)
    y = ishigami(_to_ishigami_box(design.values))
    with pytest.raises(ValueError, match=rf"shape \({design.n - 1},\); expected \({design.n},\)"):
        sobol_indices(design, y[:-1])
    y_nan = y.copy()
    y_nan[[1, 5, 9]] = np.nan
    with pytest.raises(ValueError, match=rf"3 of {design.n} values are NaN"):
        sobol_indices(design, y_nan)
    with pytest.raises(ValueError, match="all .* values equal"):
        sobol_indices(design, np.ones(design.n))
    with pytest.raises(ValueError, match="sampled with second_order=False"):
        sobol_indices(design, y, second_order=True)


def test_non_saltelli_design_is_refused():
    design = make_design("lhs", table_i(), 16, seed=0, candidates=2)
    with pytest.raises(ValueError, match="got a 'lhs' design.*'saltelli'"):
        sobol_indices(design, np.arange(16.0))
