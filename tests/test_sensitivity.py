"""Sensitivity pipeline pieces that need no FE run: nested Saltelli designs and the HTML report."""

import numpy as np
import pandas as pd
import pytest

from sampling.designs import saltelli_design
from sampling.report import oat_changes, write_report
from sampling.sensitivity import indices_table, prefix
from sampling.space import table_i


def _linear_response(values, names):
    # Target motion stand-in: depends strongly on the skin modulus and depth, a little on thickness.
    col = {n: values[:, i] for i, n in enumerate(names)}
    return 2.0 * np.log(col["skin_modulus_mpa"]) - 0.3 * col["target_depth_mm"] + 0.5 * col["skin_thickness_mm"]


def test_saltelli_designs_are_nested_so_convergence_costs_nothing():
    space = table_i()
    big, small = saltelli_design(space, 64, seed=3), saltelli_design(space, 16, seed=3)
    p = prefix(big, 16)
    assert np.array_equal(p.unit, small.unit) and p.options["N"] == 16


def test_indices_table_over_n_and_depths_ranks_the_drivers():
    space = table_i()
    design = saltelli_design(space, 256, seed=1)
    y1 = _linear_response(design.values, space.names)
    y = np.column_stack([0.5 * y1, y1])  # two "depths"
    t = indices_table(design, y, [3.0, 6.0], seed=0, ns=[64, 256])
    assert set(t["N"]) == {64, 256} and set(t["depth_mm"]) == {3.0, 6.0}
    final = t[(t["N"] == 256) & (t["depth_mm"] == 6.0)].set_index("parameter")
    order = final["ST"].sort_values(ascending=False).index[:2]
    assert set(order) == {"skin_modulus_mpa", "target_depth_mm"}
    assert final.loc["target_modulus_mpa", "ST"] < 0.02


def test_report_page_holds_the_figures_and_the_paper_comparison(tmp_path):
    sobol = pd.DataFrame(
        [{"N": n, "depth_mm": 6.0, "parameter": p, "S1": s, "S1_conf": 0.02, "ST": s + 0.01, "ST_conf": 0.02}
         for n in (32, 64) for p, s in [("skin_modulus_mpa", 0.5), ("target_depth_mm", 0.4), ("offset_mm", 0.0)]]
    )
    curves = pd.DataFrame(
        [{"parameter": p, "value": v, "motion_mm": m} for p, pts in {
            "skin_modulus_mpa": [(0.5, 1.0), (5.0, 1.8)],
            "skin_thickness_mm": [(1.0, 0.7), (2.0, 1.2)],
            "target_depth_mm": [(15.0, 1.4), (25.0, 0.65)],
        }.items() for v, m in pts]
    )

    def motion_at(name, value):
        c = curves[curves["parameter"] == name].sort_values("value")
        return float(np.interp(value, c["value"], c["motion_mm"]))

    changes = oat_changes(curves, motion_at)
    assert changes["same_sign"].all()
    path = write_report(sobol, curves, changes, tmp_path, "test report")
    page = path.read_text()
    assert page.count("data:image/png;base64,") == 3
    assert "+239 %" in page and "skin modulus" in page


def test_report_compares_fe_with_surrogate_indices(tmp_path):
    from sampling.report import surrogate_comparison

    rows = [("skin_modulus_mpa", 0.5, 0.02), ("target_depth_mm", 0.4, 0.02), ("offset_mm", 0.0, 0.01)]
    fe = pd.DataFrame([{"N": 64, "depth_mm": 6.0, "parameter": p, "S1": s, "S1_conf": c, "ST": s + 0.01, "ST_conf": c}
                       for p, s, c in rows])
    sur = fe.assign(N=16384, S1_conf=0.001, ST_conf=0.001)
    sur.loc[sur["parameter"] == "target_depth_mm", ["S1", "ST"]] = [0.2, 0.21]  # far outside both intervals
    cmp = surrogate_comparison(fe, sur, 6.0).set_index("parameter")
    assert cmp.loc["skin_modulus_mpa", "ST_agree"] and not cmp.loc["target_depth_mm", "ST_agree"]
    assert cmp.loc["offset_mm", "N_surrogate"] == 16384
    with pytest.raises(ValueError, match="no indices at 6 mm"):
        surrogate_comparison(fe, sur.assign(depth_mm=2.0), 6.0)
    curves = pd.DataFrame([{"parameter": "skin_modulus_mpa", "value": v, "motion_mm": m} for v, m in [(0.5, 1.0), (5.0, 1.8)]])
    changes = pd.DataFrame([{"parameter": "skin_modulus_mpa", "from_value": 0.5, "to_value": 5.0, "ours_pct": 80.0,
                             "paper_pct": 239.0, "same_sign": True}])
    page = write_report(fe, curves, changes, tmp_path, "t", surrogate_sobol=sur).read_text()
    assert "FE against the surrogate" in page and page.count("data:image/png;base64,") == 4
    assert "For 2 of 3 parameters" in page
