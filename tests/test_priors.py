"""The friction and support priors in the plan, which input drives the miss, and narrowing by a test push."""

import json

import numpy as np
import pytest

from fem.params import PhantomParams
from planner.estimate import PhantomEstimate
from planner import narrowing
from planner.narrowing import read_push
from planner.planning import Planner
from synthetic import synthetic_lateral
from validation.measurements import MeasurementError


@pytest.fixture(scope="module")
def planner():
    """A surrogate of the synthetic truth that knows the entry, the friction and the support's freed fraction."""
    from surrogate.dataset import from_tables
    from surrogate.train import TrainConfig, train
    from synthetic import synthetic_table

    tables = [synthetic_table(160, 51, friction=(0.0, 1.2), entry=(-8.0, 8.0)),
              synthetic_table(320, 52, support="partial", offset=(-5.0, 5.0), entry=(-8.0, 8.0), friction=(0.0, 1.2),
                              fraction=(0.35, 0.65))]
    model, _ = train(from_tables(tables, ["full", "partial"]), TrainConfig(members=4, width=48, depth=2, max_epochs=600,
                                                                          patience=80, threads=1))
    return Planner(model)


PARTIAL = PhantomParams(support="partial", offset_mm=2.0)


def _truth_push(planner, params, friction, fraction, depths=(0.5, 1.0, 1.5, 2.0), force_noise=0.002, track_noise=0.002,
                quantities=("force_n", "target_u_mm", "target_v_mm"), seed=0, scale_force=1.0):
    """A push at the naive entry from the synthetic truth (through the planning model, which fits it closely)."""
    depth = np.asarray(depths, float)
    truth = params.replaced(support_removed_fraction=fraction, entry_mm=params.offset_mm)
    cols = {k: np.full(depth.size, v) for k, v in truth.to_dict().items() if k != "schema_version"}
    cols.update(friction=np.full(depth.size, friction), indentation_mm=depth)
    p = planner.model.predict_columns(cols)
    rng = np.random.default_rng(seed)
    values = {"force_n": p.force_n * scale_force, "target_u_mm": p.u_mm, "target_v_mm": p.v_mm}
    sig = {"force_n": force_noise, "target_u_mm": track_noise, "target_v_mm": track_noise}
    return narrowing.TestPush(depth, np.full(depth.size, params.offset_mm), {q: values[q] + rng.normal(0, sig[q], depth.size) for q in quantities},
                    {q: np.full(depth.size, sig[q]) for q in quantities}, "synthetic push")


def test_default_priors_are_documented_values_in_the_users_terms():
    est = PhantomEstimate.from_params(PARTIAL)
    names = {p.name: p for p in est.priors()}
    assert set(names) == {"friction", "support_edge"}
    assert (names["friction"].mean, names["friction"].sd, names["friction"].low, names["friction"].high) == (0.3, 0.2, 0.0, 1.2)
    edge = names["support_edge"]
    assert edge.unit == "mm" and edge.mean == pytest.approx(0.0)  # half the 40 mm face freed: the edge under its centre
    cols = est.sample_columns(20000, seed=2)
    assert np.std(cols["support_removed_fraction"]) == pytest.approx(1.0 / 40.0, rel=0.03)  # 1 mm of a 40 mm face
    assert cols["friction"].min() >= 0.0 and cols["friction"].max() <= 1.2
    assert np.mean(cols["friction"]) == pytest.approx(0.3, abs=0.03)
    # With full support there is no edge to place; with known values nothing is uncertain.
    assert [p.name for p in PhantomEstimate.from_params(PhantomParams()).priors()] == ["friction"]
    assert not PhantomEstimate.from_params(PARTIAL, friction_sd=0.0, support_edge_sd_mm=0.0).uncertain
    # The hemisphere's base is a disc: its edge moves faster per unit of freed area near the middle.
    hemi = PhantomEstimate.from_params(PhantomParams(geometry="hemisphere", support="partial"))
    assert 0 < hemi.edge_per_fraction_mm() < 100
    for field, bad in (("friction", -0.1), ("friction", 1.5), ("friction_sd", -1.0), ("support_edge_sd_mm", -0.5)):
        with pytest.raises(ValueError, match=f"PhantomEstimate.{field}: got"):
            PhantomEstimate(**{field: bad})


def test_the_plan_samples_friction_and_support_and_names_what_drives_the_miss(planner):
    exact = planner.plan(PhantomEstimate.from_params(PARTIAL, friction=0.3, friction_sd=0.0, support_edge_sd_mm=0.0))
    plan = planner.plan(PARTIAL)
    assert exact.input_samples == 0 and plan.input_samples == 256
    assert plan.residual_miss_hi_mm > 3 * exact.residual_miss_hi_mm
    by = {d["name"]: d for d in plan.inputs}
    assert by["friction"]["source"] == "prior" and by["friction"]["stated"] == "0.3 \u00b1 0.2"
    assert by["support_edge"]["stated"].startswith("x = 0.0 \u00b1 1.0 mm")
    # Each input known exactly takes a share of the bound off; the friction (whose push factor varies 3x over
    # the prior) most.
    assert by["friction"]["bound_if_known_mm"] < by["support_edge"]["bound_if_known_mm"] <= 1.05 * plan.residual_miss_hi_mm
    tight = planner.plan(PARTIAL, tolerance_mm=0.5 * plan.residual_miss_hi_mm)
    assert tight.status == "refused"
    assert "most of it comes from the friction coefficient (indentor/skin) (0.3 \u00b1 0.2)" in tight.reasons[0]
    assert "plan --measurements" in tight.reasons[0]
    # Known assumptions are stated too.
    assert {d["name"]: d["source"] for d in exact.inputs} == {"friction": "given", "support_edge": "given"}
    assert "friction coefficient (indentor/skin)" in plan.summary() and "prior" in plan.summary()
    # Full support: no sideways push for the friction to change, so it drives nothing.
    full = planner.plan(PhantomParams(offset_mm=2.0))
    assert full.ok and {d["name"] for d in full.inputs} == {"friction"}


def test_the_bound_with_an_input_known_matches_a_plan_made_knowing_it(planner):
    """``bound_if_known_mm`` re-aims the plan's draws to first order along the entry instead of searching
    again: it must agree with a plan that is given the input exactly (at the draws' mean) and searches."""
    plan = planner.plan(PARTIAL, tolerance_mm=100.0, samples=4096)
    by = {d["name"]: d for d in plan.inputs}
    cols = PhantomEstimate.from_params(PARTIAL).sample_columns(4096, seed=0)
    known = planner.plan(PhantomEstimate.from_params(PARTIAL, friction=float(np.mean(cols["friction"])), friction_sd=0.0),
                         tolerance_mm=100.0, samples=4096)
    assert by["friction"]["bound_if_known_mm"] == pytest.approx(known.residual_miss_hi_mm, rel=0.1, abs=0.01)


def test_a_test_push_narrows_the_priors_and_the_remade_plan_hits_the_truth(planner):
    truth_f, truth_frac = 0.3, 0.45
    push = _truth_push(planner, PARTIAL, truth_f, truth_frac)
    before = planner.plan(PARTIAL, tolerance_mm=100.0)
    after = planner.plan(PARTIAL, tolerance_mm=100.0, measurements=push)
    nw = after.narrowing
    assert nw["source"] == "synthetic push" and nw["observations"] == 12 and nw["effective_draws"] >= 128
    assert nw["chi2_p_value"] > 1e-3
    post = {d["name"]: d for d in nw["inputs"]}
    assert post["support_edge"]["narrowed"] and post["friction"]["narrowed"]
    assert abs(post["support_edge"]["mean"] - 2.0) < 3 * post["support_edge"]["sd"]  # fraction 0.45: the edge at x = 2 mm
    assert after.residual_miss_hi_mm < 0.5 * before.residual_miss_hi_mm

    def miss(plan):  # the synthetic truth's lateral miss at the plan's entry
        e = PARTIAL.offset_mm + plan.entry_shift_mm
        return abs(PARTIAL.offset_mm + synthetic_lateral(PARTIAL.offset_mm, e, "partial", 6.0, truth_f, truth_frac) - e)

    assert miss(after) <= after.residual_miss_hi_mm
    assert miss(after) < 0.5 * miss(before) or miss(before) < 0.02
    assert {d["name"]: d["source"] for d in after.inputs}["friction"] == "narrowed by synthetic push"
    assert "test push      synthetic push" in after.summary()


def test_force_alone_cannot_place_the_support_and_the_plan_says_so(planner):
    push = _truth_push(planner, PARTIAL, 0.3, 0.5, depths=np.arange(1.0, 7.0), quantities=("force_n",))
    plan = planner.plan(PARTIAL, measurements=push, tolerance_mm=1e-3)
    post = {d["name"]: d for d in plan.narrowing["inputs"]}
    assert not post["support_edge"]["narrowed"]
    assert plan.status == "refused"
    edge = {d["name"]: d for d in plan.inputs}["support_edge"]
    assert edge["source"] == "prior, not narrowed by synthetic push"
    # With the support known, the same force curve narrows the friction.
    known_support = planner.plan(PhantomEstimate.from_params(PARTIAL, support_edge_sd_mm=0.0), measurements=push)
    assert {d["name"]: d for d in known_support.narrowing["inputs"]}["friction"]["narrowed"]


def test_a_push_no_input_explains_is_refused_not_fitted(planner):
    push = _truth_push(planner, PARTIAL, 0.3, 0.5, scale_force=1.6)  # 60 % more force than any friction gives
    plan = planner.plan(PARTIAL, measurements=push)
    assert plan.status == "refused" and plan.entry_shift_mm is None
    assert any("does not fit the model at any plausible input" in r and "targetmotion diagnose" in r for r in plan.reasons)
    with pytest.raises(ValueError, match="nothing to narrow"):
        planner.plan(PhantomEstimate.from_params(PARTIAL, friction_sd=0.0, support_edge_sd_mm=0.0), measurements=push)


def test_a_model_that_never_varied_friction_refuses_to_plan_with_it_uncertain():
    from surrogate.dataset import from_tables
    from surrogate.train import TrainConfig, train
    from synthetic import synthetic_table

    model, _ = train(from_tables([synthetic_table(60, 41)], ["full"]), TrainConfig(members=2, width=16, depth=1, max_epochs=50,
                                                                                  patience=20, threads=1))
    plan = Planner(model).plan(PhantomParams(offset_mm=2.0))
    assert plan.status == "refused"
    assert "this model knows the friction coefficient (indentor/skin) only at 0.1" in plan.reasons[0]
    assert "to plan with 0.1 assumed, give --friction 0.1 --friction-sd 0" in plan.reasons[0]
    assert Planner(model).plan(PhantomEstimate.from_params(PhantomParams(offset_mm=2.0), friction=0.1, friction_sd=0.0)).ok


def test_push_files_are_read_with_clear_errors(tmp_path):
    good = tmp_path / "push.csv"
    good.write_text("indentation_mm,force_n,target_u_mm,target_v_mm\n0.5,0.04,0.01,0.1\n1.0,0.08,0.02,0.2\n")
    push = read_push(good, PARTIAL, force_sigma_n=0.005, sigma_mm=0.01)
    assert push.measured == ["force_n", "target_u_mm", "target_v_mm"] and push.observations == 6
    assert list(push.entry_mm) == [2.0, 2.0]  # no entry_mm column: the naive entry, straight above the target
    with pytest.raises(MeasurementError, match=r"push.csv: force_n is given without its uncertainty; add a force_sigma_n column "
                                               r"or pass --force-sigma-n"):
        read_push(good, PARTIAL, sigma_mm=0.01)
    cases = {
        "indentation_mm,force_n\n": "no rows",
        "depth,force_n\n1,0.1\n": "missing required column",
        "indentation_mm,sigma_mm\n1,0.01\n": "no measured quantity",
        "indentation_mm,force_n,force_sigma_n\n1,0.1,0\n": "column force_sigma_n: got 0",
        "indentation_mm,force_n,geometry\n1,0.1,hemisphere\n": "the plan is for the cube phantom",
        "indentation_mm,force_n,force_sigma_n\n0,0.1,0.01\n": "rows are at depths above 0 mm",
        "indentation_mm,force_n,force_sigma_n\n1,5e4,0.01\n": "column force_n: got 50000",
    }
    for text, message in cases.items():
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(MeasurementError, match=message):
            read_push(bad, PARTIAL)


def test_plan_command_takes_priors_and_a_push(planning_model_dir, tmp_path, capsys):
    from planner.cli import main

    base = ["plan", "--model", str(planning_model_dir), "--support", "partial", "--offset-mm", "2", "--json"]
    assert main(base + ["--friction-sd", "0", "--friction", "0.1", "--support-edge-sd-mm", "0", "--tolerance-mm", "50"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["input_samples"] == 0 and {d["name"]: d["source"] for d in doc["inputs"]} == {"friction": "given", "support_edge": "given"}
    push = tmp_path / "push.csv"
    push.write_text("indentation_mm,force_n,force_sigma_n,target_u_mm,target_v_mm,sigma_mm\n"
                    "1,0.5,0.005,0.2,0.4,0.01\n2,1.0,0.005,0.4,0.8,0.01\n")
    code = main(base + ["--measurements", str(push), "--tolerance-mm", "50"])
    doc = json.loads(capsys.readouterr().out)
    assert code in (0, 3) and doc["narrowing"]["source"] == str(push) and doc["narrowing"]["observations"] == 6
    assert main(base + ["--measurements", str(tmp_path / "none.csv")]) == 2
    assert "none.csv: no such file" in capsys.readouterr().err
    assert main(base + ["--friction", "3"]) == 2
    assert "PhantomEstimate.friction: got 3" in capsys.readouterr().err


def test_edges_of_the_input_space_are_refused_not_guessed(planner):
    """A push deeper than the model was trained is refused; the hemisphere's partial support at its fraction
    bounds still plans; negative friction is flagged, never answered as NaN; poisson and indentor carry over."""
    deep = _truth_push(planner, PARTIAL, 0.3, 0.5, depths=(12.0, 15.0))
    plan = planner.plan(PARTIAL, measurements=deep)
    assert plan.status == "refused" and any("outside the surrogate's trained space for" in r for r in plan.reasons)
    for f in (0.05, 0.9):
        est = PhantomEstimate.from_params(PhantomParams(geometry="hemisphere", support="partial", support_removed_fraction=f))
        assert est.edge_per_fraction_mm() > 0 and est.priors()[-1].label == "where the base's support ends"
    cols = {k: np.array([v]) for k, v in PhantomParams().to_dict().items() if k != "schema_version"}
    cols.update(friction=np.array([-0.05]), indentation_mm=np.array([6.0]))
    assert bool(planner.model.predict_columns(cols).extrapolating[0])
    est = PhantomEstimate.from_params(PhantomParams(poisson_ratio=0.45))
    assert est.mean_params().poisson_ratio == 0.45
    assert planner.plan(est).status == "refused"  # the model was trained at 0.3 only


def test_a_sampled_plans_extrapolation_is_read_at_its_planned_entry(planner, monkeypatch):
    """The draws are predicted at a first guess of the entry; whether they lie outside the trained inputs is
    read where the plan puts the needle, and the model's check alone agrees with its predictions' flags."""
    seen = []
    real = planner.model.extrapolation

    def spy(cols, explain=True):  # noqa: ANN001, ANN202
        seen.append({c: np.array(v) for c, v in cols.items()})
        return real(cols, explain)

    monkeypatch.setattr(planner.model, "extrapolation", spy)
    plan = planner.plan(PARTIAL)
    assert plan.status == "ok" and seen
    np.testing.assert_allclose(seen[0]["entry_mm"], PARTIAL.offset_mm + plan.entry_shift_mm, atol=1e-9)
    cols = {**seen[0], "entry_mm": np.linspace(-12.0, 12.0, seen[0]["entry_mm"].size)}  # some outside the trained -8..8
    flags, _ = real(cols)
    assert flags.any() and not flags.all()
    assert np.array_equal(flags, planner.model.predict_columns(cols).extrapolating)
