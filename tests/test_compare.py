"""``targetmotion compare`` on measurement files made from the FE model with known deviations."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from fem.params import DEFAULT_TARGET_DEPTH_MM, ModelConfig, PhantomParams
from planner.cli import main
from validation.compare import compare, holm
from validation.measurements import MeasurementError
from validation.predict import Predictor

COARSE = ModelConfig(mesh_refinement=0.5)
CASES = (("cube", "full"), ("cube", "partial"), ("hemisphere", "full"))
DEPTHS = (2.0, 4.0, 6.0)
NOISE_MM = 0.004


@pytest.fixture(scope="module")
def fe_store(tmp_path_factory):
    return tmp_path_factory.mktemp("fe-cache")


@pytest.fixture(scope="module")
def curves(fe_store):
    """The coarse FE model's motion curves of the three cases (run once; the store keeps them)."""
    pred = Predictor(config=COARSE, kind="fe", cache=fe_store)
    out = {}
    for geo, sup in CASES:
        params = PhantomParams(geometry=geo, support=sup, target_depth_mm=DEFAULT_TARGET_DEPTH_MM[geo])
        out[(geo, sup)] = pred.curve(params, [6.0])[0]
    return out


def measurements(curves, seed: int, scale=None, repeats: int = 3) -> pd.DataFrame:
    """A measurement file: the model's motion (times ``scale(geo, sup, depth)``) with noise, n repeats."""
    rng = np.random.default_rng(seed)
    rows = []
    for (geo, sup), curve in curves.items():
        for d in DEPTHS:
            truth = float(curve.at(np.array([d]))[0]) * (scale(geo, sup, d) if scale else 1.0)
            for k in range(1, repeats + 1):
                rows.append({"condition": f"{geo}-{sup}-{d:g}mm", "geometry": geo, "support": sup, "indentation_mm": d,
                             "repeat": k, "target_motion_mm": truth + rng.normal(0.0, NOISE_MM)})
    return pd.DataFrame(rows)


def test_the_same_model_agrees_within_the_noise(curves, fe_store):
    """The null case over 60 noise seeds: the lack-of-fit test and the group ranking keep their 5 % levels."""
    pred = Predictor(config=COARSE, kind="fe", cache=fe_store)
    lof_hits = group_hits = 0
    for seed in range(60):
        c = compare(measurements(curves, seed=100 + seed), pred)
        lof = c.overall["lack_of_fit"]
        assert lof["tested"] and lof["df_lof"] == 9 and lof["df_pe"] == 18
        lof_hits += lof["significant"]
        group_hits += not c.failing.empty
    assert pred.fe_runs == 0  # every run came from the store
    assert lof_hits <= 6 and group_hits <= 6  # at most 10 % false alarms (binomial(60, 0.05): P(> 6) = 4 %)
    assert c.overall["pooled_sd_mm"] == pytest.approx(NOISE_MM, rel=0.5)


def test_force_is_compared_with_its_own_uncertainty(curves, fe_store, tmp_path):
    """A force 10 % above the model's on the hemisphere only: the force's own lack-of-fit test sees it, its
    deviating points are the hemisphere's, and the motion (unchanged) still agrees."""
    pred = Predictor(config=COARSE, kind="fe", cache=fe_store)
    rng = np.random.default_rng(5)

    def with_force(df, factor):
        out = df.copy()
        model = [float(curves[(g, s)].at(np.array([d]), "force_n")[0]) for g, s, d in
                 zip(out["geometry"], out["support"], out["indentation_mm"])]
        out["force_n"] = np.array(model) * [factor(g) for g in out["geometry"]] + rng.normal(0.0, 0.005, len(out))
        return out

    same = compare(with_force(measurements(curves, seed=7), lambda g: 1.0), pred)
    assert not same.overall["force"]["lack_of_fit"]["significant"]
    assert same.overall["force"]["pooled_sd_n"] == pytest.approx(0.005, rel=0.5)
    stiffer = compare(with_force(measurements(curves, seed=7), lambda g: 1.1 if g == "hemisphere" else 1.0), pred)
    f = stiffer.overall["force"]
    assert f["lack_of_fit"]["significant"]
    assert stiffer.overall["lack_of_fit"]["F"] == same.overall["lack_of_fit"]["F"]  # the motion's test is untouched
    deviating = stiffer.points[stiffer.points["force_verdict"] == "deviates"]
    assert len(deviating) >= 2 and (deviating["geometry"] == "hemisphere").all()
    row = stiffer.to_dict()["points"][0]
    assert {"measured_force_n", "predicted_force_n", "force_z", "force_verdict"} <= set(row)
    assert "indentor force: RMSE" in stiffer.summary()
    from validation.report import write_report

    made = write_report(stiffer, tmp_path)
    assert made["force"].name == "force_measured_vs_predicted.png" and made["force"].stat().st_size > 1000


def test_a_drop_at_the_deepest_hemisphere_indentation_is_found_and_ranked_first(curves, fe_store):
    rupture = lambda geo, sup, d: 0.6 if (geo == "hemisphere" and d == 6.0) else 1.0  # noqa: E731
    c = compare(measurements(curves, seed=2, scale=rupture), Predictor(config=COARSE, kind="fe", cache=fe_store))
    lof = c.overall["lack_of_fit"]
    assert lof["significant"] and lof["p_value"] < 1e-6
    worst = c.failing.iloc[0]
    assert (worst["family"], worst["group"]) == ("case x indentation", "hemisphere/full at 6 mm")
    assert worst["bias_mm"] > 0  # the model overestimates, as in the paper's Fig. 8
    pts = c.points.set_index("condition")
    assert pts.loc["hemisphere-full-6mm", "verdict"] == "deviates"
    others = pts.drop(index="hemisphere-full-6mm")
    assert (others["verdict"] == "agrees").sum() >= 7
    assert "hemisphere/full at 6 mm" in c.where_it_fails()[0]


def test_one_repeat_falls_back_to_the_stated_uncertainty(curves, fe_store):
    df = measurements(curves, seed=3, repeats=1)
    pred = Predictor(config=COARSE, kind="fe", cache=fe_store)
    with pytest.raises(MeasurementError, match="one repeat only and no sigma_mm.*--sigma-mm"):
        compare(df, pred)
    c = compare(df, pred, sigma_mm=NOISE_MM)
    assert not c.overall["lack_of_fit"]["tested"]
    assert "noise and model error cannot be separated" in c.overall["lack_of_fit"]["reason"]
    assert any("one repeat" in n for n in c.notes)
    np.testing.assert_allclose(c.points["u_mm"], NOISE_MM)


def test_time_series_read_the_model_at_the_indentors_position(curves, fe_store):
    curve = curves[("cube", "full")]
    rows = [{"condition": "c", "geometry": "cube", "support": "full", "indentation_mm": 4.0, "repeat": k,
             "time_s": t, "indentation_speed_mm_s": 2.0, "target_motion_mm": float(curve.at(np.array([min(2 * t, 4.0)]))[0])}
            for k in (1, 2) for t in (0.5, 1.0, 2.0, 3.0)]
    df = pd.DataFrame(rows)
    df.loc[df["repeat"] == 2, "target_motion_mm"] += 0.001
    c = compare(df, Predictor(config=COARSE, kind="fe", cache=fe_store))
    np.testing.assert_allclose(c.points["model_depth_mm"], [1.0, 2.0, 4.0, 4.0])
    assert set(c.groups["family"]) >= {"time"} and any("quasi-static" in n for n in c.notes)
    np.testing.assert_allclose(c.points["error_mm"], -0.0005, atol=1e-9)


def test_bad_conditions_are_refused_by_name(curves, fe_store):
    pred = Predictor(config=COARSE, kind="fe", cache=fe_store)
    df = measurements(curves, seed=4)
    mixed = df.copy()
    mixed.loc[1, "indentation_mm"] = 5.0
    with pytest.raises(MeasurementError, match=r"condition 'cube-full-2mm': column indentation_mm differs"):
        compare(mixed, pred)
    shallow = df.copy()
    shallow["target_depth_mm"] = np.where(shallow["geometry"] == "cube", 3.0, 38.0)
    with pytest.raises(MeasurementError, match=r"condition 'cube-full-2mm' \(row 2\): the model cannot run it: .*target_depth_mm"):
        compare(shallow, pred)
    twice = pd.concat([df, df.iloc[:1]], ignore_index=True)
    with pytest.raises(MeasurementError, match="has repeat 1 twice"):
        compare(twice, pred)


def test_holm_adjustment():
    np.testing.assert_allclose(holm(np.array([0.01, 0.04, 0.03, 0.5])), [0.04, 0.09, 0.09, 0.5])


def test_surrogate_answers_where_it_covers_and_says_why_not(planning_model_dir, curves):
    from surrogate.model import Surrogate

    df = measurements(curves, seed=5)
    df = df[df["geometry"] == "cube"]
    auto = Predictor(config=ModelConfig(), kind="auto", surrogate_ref=str(planning_model_dir), cache=None)
    c = compare(df, auto)
    assert set(c.points["model"]) == {"surrogate"} and auto.fe_runs == 0
    model = Surrogate.load(planning_model_dir)
    p = model.predict([PhantomParams(support="partial")], np.array([4.0]))
    got = c.points.set_index("condition").loc["cube-partial-4mm", "predicted_mm"]
    assert got == pytest.approx(float(p.motion_mm[0]), rel=2e-3)  # read off the 41-point curve
    strict = Predictor(config=COARSE, kind="surrogate", surrogate_ref=str(planning_model_dir), cache=None)
    with pytest.raises(ValueError, match="mesh_refinement differs from the surrogate's training data"):
        compare(df, strict)


def test_cli_report_and_mlflow_run(curves, fe_store, tmp_path, monkeypatch, capsys):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    path = tmp_path / "m.csv"
    rupture = lambda geo, sup, d: 0.6 if (geo == "hemisphere" and d == 6.0) else 1.0  # noqa: E731
    measurements(curves, seed=6, scale=rupture).to_csv(path, index=False)
    (tmp_path / "c.json").write_text(json.dumps(COARSE.to_dict()))
    out = tmp_path / "report"
    assert main(["compare", "--measurements", str(path), "--config", str(tmp_path / "c.json"), "--model", "fe",
                 "--cache", str(fe_store), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["overall"]["lack_of_fit"]["significant"] and "hemisphere/full at 6 mm" in doc["where_it_fails"][0]
    for name in ("index.html", "fig8_measured_vs_predicted.png", "residuals_by_group.png", "residual_map.png", "points.csv"):
        assert (out / name).stat().st_size > 0, name
    assert "Where it fails" in (out / "index.html").read_text()
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("validation")
    run = client.search_runs([exp.experiment_id])[0]
    assert run.data.metrics["rmse_mm"] == pytest.approx(doc["overall"]["rmse_mm"])
    assert run.data.params["data_hash"] == doc["data_hash"]
    assert any(k.startswith("rmse_mm.case_x_indentation") for k in run.data.metrics)
    assert {a.path for a in client.list_artifacts(run.info.run_id)} >= {"index.html", "fig8_measured_vs_predicted.png"}
    bad = tmp_path / "bad.csv"
    pd.read_csv(path).drop(columns=["repeat"]).to_csv(bad, index=False)
    assert main(["compare", "--measurements", str(bad), "--no-mlflow"]) == 2
    assert "missing required column(s) repeat" in capsys.readouterr().err
