"""The planner: aims that put the displaced target on the needle path, refusals, the record and the CLI."""

import json
import re

import numpy as np
import pytest

from fem.params import PhantomParams
from planner.estimate import PhantomEstimate
from planner.planning import Plan, Planner


@pytest.fixture(scope="module")
def planner(planning_model_dir):
    return Planner.load(str(planning_model_dir))


def known(params, friction=0.1):
    """The phantom with the friction and the support known exactly (no priors to sample)."""
    return PhantomEstimate.from_params(params, friction=friction, friction_sd=0.0, support_edge_sd_mm=0.0)


def _lateral_after(planner, params, relative_offset, depth=6.0):
    """The surrogate's lateral target position off the needle axis for a given misalignment."""
    p = planner.predict(params.replaced(offset_mm=relative_offset), depth)
    return relative_offset + p["displacement_mm"][0], p["displacement_mm"][1]


@pytest.mark.parametrize("support, offset", [("full", 0.0), ("full", 3.0), ("partial", 0.0), ("partial", 2.0)])
def test_plan_puts_the_displaced_target_on_the_needle_path(planner, support, offset):
    params = PhantomParams(support=support, offset_mm=offset)
    plan = planner.plan(known(params), 6.0, tolerance_mm=5.0)  # the entry-blind model's approximation is near 1 mm
    assert plan.ok and not plan.extrapolating and plan.input_samples == 0, plan.reasons
    # The needle enters entry_shift_mm beyond the naive entry above the target: misalignment -entry_shift_mm.
    lateral, axial = _lateral_after(planner, params, -plan.entry_shift_mm)
    # The displaced target lies on the shifted needle's axis, up to what the trained offsets allow (with full
    # support the root sits at offset 0, the edge of the trained range, where a small model is a little off).
    assert plan.residual_miss_mm == pytest.approx(abs(lateral), abs=2e-3)
    assert abs(lateral) < (0.01 if support == "partial" else 0.08)
    assert plan.depth_correction_mm == pytest.approx(axial, abs=1e-6)
    assert plan.insertion_depth_mm == pytest.approx(params.target_depth_mm + axial)
    assert plan.residual_miss_mm < 0.1 * plan.naive_miss_mm
    assert plan.residual_miss_hi_mm >= plan.residual_miss_mm
    if support == "partial":  # the sideways push is compensated by aiming to the far side
        assert plan.entry_shift_mm > 0.3
    else:
        assert plan.entry_shift_mm == pytest.approx(0.0, abs=0.05)
    # The naive aim enters straight above the target, so a misaligned phantom is no miss in itself: its miss is
    # the motion at that entry.
    assert plan.naive_entry_point_mm[0] == pytest.approx(offset)
    assert plan.naive_miss_mm == pytest.approx(plan.naive_motion_mm, rel=0.02)  # hypot(u, v) against the motion output
    assert plan.naive_motion_mm == pytest.approx(planner.predict(params.replaced(offset_mm=0.0), 6.0)["motion_mm"], rel=1e-6)
    # Entry point and direction in phantom coordinates: the cube's top face, needle along -z.
    assert plan.needle_direction == (0.0, 0.0, -1.0)
    assert plan.entry_point_mm[0] == pytest.approx(offset + plan.entry_shift_mm) and plan.entry_point_mm[2] == pytest.approx(41.5)


def test_plan_record_round_trips_and_validates(planner):
    plan = planner.plan(PhantomParams(support="partial"), 4.0)
    again = Plan.from_json(plan.to_json())
    assert again == plan
    with pytest.raises(ValueError, match="Plan.status"):
        Plan.from_dict({**plan.to_dict(), "status": "maybe"})
    with pytest.raises(ValueError, match="unknown field"):
        Plan.from_dict({**plan.to_dict(), "colour": 1})


def test_extrapolation_and_a_tight_tolerance_are_refused_with_reasons(planner):
    outside = planner.plan(PhantomParams(skin_modulus_mpa=40.0))
    assert outside.status == "refused" and outside.extrapolating
    # In the user's terms and units, not the model's features.
    assert re.search(r"skin modulus 40 MPa is outside the trained range 0\.05\d? to (4\.\d|5) MPa \(at the given gel modulus\)", outside.reasons[0]), outside.reasons
    assert outside.entry_shift_mm is None and outside.entry_point_mm is None and outside.insertion_depth_mm is None
    thick = planner.plan(PhantomParams(skin_thickness_mm=2.6))
    assert re.search(r"skin thickness 2\.6 mm is outside the trained range 1 to 2 mm$", thick.reasons[0]), thick.reasons
    hemi = planner.plan(PhantomParams(geometry="hemisphere"))
    assert hemi.status == "refused" and any(re.search(r"geometry hemisphere: this case was not in the model's training data", r)
                                            for r in hemi.reasons), hemi.reasons
    poisson = planner.plan(PhantomParams(poisson_ratio=0.45))
    assert re.search(r"Poisson ratio 0\.45, but the model was trained at 0\.3 only", poisson.reasons[0]), poisson.reasons
    tight = planner.plan(PhantomParams(), tolerance_mm=1e-6)
    assert tight.status == "refused" and "exceeds the tolerance" in tight.reasons[0]
    with pytest.raises(ValueError, match="indentation_mm"):
        planner.plan(PhantomParams(), -1.0)
    with pytest.raises(ValueError, match="tolerance_mm"):
        planner.plan(PhantomParams(), tolerance_mm=0.0)


def test_an_uncertain_estimate_widens_the_bound_and_is_reproducible(planner):
    exact = planner.plan(PhantomEstimate(support="partial", friction=0.1, friction_sd=0.0, support_edge_sd_mm=0.0))
    assert exact.input_samples == 0
    est = PhantomEstimate(support="partial", skin_modulus_ratio_sd=10.0, target_depth_sd_mm=0.5, skin_thickness_sd_mm=0.1,
                          friction=0.1, friction_sd=0.0, support_edge_sd_mm=0.0)
    a, b = planner.plan(est, samples=256, seed=3), planner.plan(est, samples=256, seed=3)
    assert a.input_samples == 256 and a.entry_shift_mm == b.entry_shift_mm
    assert a.residual_miss_hi_mm > exact.residual_miss_hi_mm
    assert a.motion_lo_mm < exact.motion_mm < a.motion_hi_mm
    assert abs(a.entry_shift_mm - exact.entry_shift_mm) < 0.2


def test_estimate_record_validates_and_samples():
    with pytest.raises(ValueError, match="skin_modulus_ratio_sd"):
        PhantomEstimate(skin_modulus_ratio_sd=-1.0)
    with pytest.raises(ValueError, match="target_depth_mm"):
        PhantomEstimate(target_depth_mm=3.0)  # the target would poke through the skin
    est = PhantomEstimate(skin_modulus_ratio=20.0, skin_modulus_ratio_sd=4.0)
    cols = est.sample_columns(20000, seed=1)
    assert np.mean(cols["skin_modulus_mpa"]) == pytest.approx(0.2, rel=0.02)
    assert np.std(cols["skin_modulus_mpa"]) == pytest.approx(0.04, rel=0.05)
    assert PhantomEstimate.from_json(est.to_json()) == est


def test_plan_command_json_summary_and_bad_input(planning_model_dir, tmp_path, capsys):
    from planner.cli import main

    model = ["--model", str(planning_model_dir)]
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"support": "partial", "offset_mm": 1.0}))
    assert main(["plan", "--params", str(params), "--indentation-mm", "5", *model, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "ok" and doc["params"]["support"] == "partial" and doc["indentation_mm"] == 5.0
    assert main(["plan", "--support", "partial", *model]) == 0
    out = capsys.readouterr().out
    assert "planned aim    enter +" in out and "naive aim      enter straight above the target" in out
    assert re.search(r"miss = distance from where the tip ends to where the target ends", out)
    # A refused plan exits 3 and prints its reasons but no aim.
    assert main(["plan", "--skin-modulus-mpa", "40", *model]) == 3
    out = capsys.readouterr().out
    assert "REFUSED: no aim is given" in out and "planned aim" not in out and "skin modulus 40 MPa" in out
    assert main(["plan", "--skin-modulus-mpa", "40", *model, "--json"]) == 3
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "refused" and doc["entry_point_mm"] is None and doc["entry_shift_mm"] is None
    assert main(["plan", "--target-depth-mm", "3", *model]) == 2
    assert "target_depth_mm" in capsys.readouterr().err
    est = tmp_path / "e.json"
    est.write_text(PhantomEstimate(support="partial", skin_modulus_ratio_sd=5.0).to_json())
    assert main(["plan", "--elastography", str(est), *model, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["input_samples"] == 256
    # One minimum of draws everywhere; too few for the level's bound is a refusal with the reason.
    assert main(["plan", "--elastography", str(est), "--samples", "1", *model]) == 2
    assert re.search(r"plan\.samples: got 1; allowed: a whole number from 16 to 65536", capsys.readouterr().err)
    assert main(["plan", "--elastography", str(est), "--samples", "16", *model]) == 3
    assert re.search(r"16 input draws are too few for a 90 % bound \(at least 100 needed\)", capsys.readouterr().out)
    assert main(["plan", "--elastography", str(est), "--skin-modulus-mpa", "1", *model]) == 2
    assert "--skin-modulus-mpa" in capsys.readouterr().err


def test_demo_plans_the_paper_phantoms_and_writes_the_summary(planning_model_dir, tmp_path, capsys):
    from planner.cli import main

    assert main(["demo", "--model", str(planning_model_dir), "--out", str(tmp_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["plans"]) == {"cube_full", "cube_partial", "hemisphere", "cube_partial_push"}
    assert doc["plans"]["cube_full"]["status"] == "ok"
    assert {d["name"] for d in doc["plans"]["cube_partial"]["inputs"]} == {"friction", "support_edge"}
    assert doc["plans"]["hemisphere"]["status"] == "refused"  # the synthetic model never saw a hemisphere
    # The shipped test push is FE's, which the synthetic model cannot explain: refused, and said why.
    pushed = doc["plans"]["cube_partial_push"]
    assert pushed["narrowing"]["source"].endswith("test_push.csv")
    assert pushed["status"] == "refused" and any("does not fit the model" in r for r in pushed["reasons"])
    page = (tmp_path / "index.html").read_text()
    assert "case 2: cube, partial support" in page and "data:image/png;base64," in page
    assert "narrowed by a test push" in page
    assert json.loads((tmp_path / "plans.json").read_text())["cube_full"]["params"]["support"] == "full"
    assert "(mm)" in page and "Table I baseline" in page and page.count("case 1: cube, full support") == 1


def test_a_model_that_knows_the_entry_plans_over_it_with_no_approximation():
    """Trained with the needle's entry varied (as the FE model moves it), the planner searches the entry itself:
    no target-shift approximation in the bound, and the synthetic truth's target ends on the needle path,
    where the target-shift model (trained at entry 0) would miss it by the entry's extra push."""
    from surrogate.dataset import from_tables
    from surrogate.train import TrainConfig, train
    from synthetic import synthetic_lateral, synthetic_table

    tables = [synthetic_table(160, 31), synthetic_table(300, 32, support="partial", offset=(-5.0, 5.0), entry=(-8.0, 8.0))]
    model, _ = train(from_tables(tables, ["full", "partial_entry"]), TrainConfig(members=4, width=48, depth=2, max_epochs=600,
                                                                              patience=80, threads=1))
    aware = Planner(model)
    assert aware.knows_entry("cube_partial") and not aware.knows_entry("cube_full")
    params = PhantomParams(support="partial", offset_mm=1.0)
    plan = aware.plan(known(params), 6.0)  # models without friction data: the paper's 0.1 given as known
    assert plan.ok and plan.approximation_mm == 0.0
    entry = params.offset_mm + plan.entry_shift_mm
    miss = params.offset_mm + synthetic_lateral(params.offset_mm, entry, "partial", 6.0) - entry
    assert abs(miss) < 0.02, miss
    # The same target with a model that never moved the needle: the truth's extra push is a miss.
    shifted = PhantomParams(support="partial", offset_mm=1.0)
    blind = Planner(train(from_tables([tables[0], synthetic_table(300, 33, support="partial", offset=(-5.0, 5.0))],
                                      ["full", "partial"]), TrainConfig(members=4, width=48, depth=2, max_epochs=600,
                                                                        patience=80, threads=1))[0])
    other = blind.plan(known(shifted), 6.0)
    e2 = shifted.offset_mm + other.entry_shift_mm
    assert other.approximation_mm > 0
    assert abs(shifted.offset_mm + synthetic_lateral(shifted.offset_mm, e2, "partial", 6.0) - e2) > 5 * abs(miss)


def test_the_hemisphere_insertion_depth_is_counted_from_the_entry_point_on_the_skin():
    """Off the reference line the hemisphere's skin lies deeper along the needle: the needle advances from where
    it enters, so the tip ends at the planned depth below the reference line."""
    from fem.geometry import phantom_geometry
    from planner.planning import Planner

    planner = Planner.load("champion")
    params = PhantomParams(geometry="hemisphere", offset_mm=2.5)
    plan = planner.plan(params, 6.0, tolerance_mm=10.0)
    assert plan.ok, plan.reasons
    g = phantom_geometry(params)
    tip = np.asarray(plan.entry_point_mm) + plan.insertion_depth_mm * np.asarray(plan.needle_direction)
    assert (tip - g.reference_origin) @ g.axis == pytest.approx(params.target_depth_mm + plan.depth_correction_mm, abs=1e-9)
    assert plan.insertion_depth_mm < params.target_depth_mm + plan.depth_correction_mm - 1.0  # the skin is ~1.2 mm deeper
    with pytest.raises(ValueError, match="PhantomParams.entry_mm: got 2; the plan chooses the entry point"):
        planner.plan(params.replaced(entry_mm=2.0))
    assert plan.approximation_mm == 0.0  # the shipped champion takes the hemisphere's entry itself
    moved = planner.predict(params.replaced(entry_mm=2.0))
    assert moved["displacement_mm"][0] != planner.predict(params)["displacement_mm"][0]
