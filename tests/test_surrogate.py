"""The surrogate on synthetic campaign tables with a known response (no FE runs)."""

import json

import numpy as np
import pandas as pd
import pytest

from fem.params import PhantomParams
from surrogate.dataset import MIN_RUNS, from_tables
from surrogate.evaluate import evaluate
from surrogate.model import ModelFileError, Surrogate
from surrogate.train import TrainConfig, conformal_quantile, train
from synthetic import synthetic_table

@pytest.fixture(scope="module")
def trained():
    data = from_tables([synthetic_table(320, 1)], ["synthetic"])
    model, history = train(data, TrainConfig(members=4, width=64, depth=2, max_epochs=400, patience=60, threads=1))
    return model, history


def test_accuracy_and_calibrated_coverage_on_unseen_runs(trained):
    model, history = trained
    assert history["epochs"] <= 400 and history["best_val_loss"] < history["val_loss"][0]
    m, pred = evaluate(model, {"test": synthetic_table(60, 2)})
    assert m["overall"]["median_rel_error"] < 0.01
    assert 0.80 <= m["overall"]["coverage_90"] <= 0.98


def test_save_load_round_trip_without_pickles(trained, tmp_path):
    model, _ = trained
    model.save(tmp_path / "m")
    again = Surrogate.load(tmp_path / "m")
    p1 = model.predict(PhantomParams(), [2.0, 6.0])
    p2 = again.predict(PhantomParams(), [2.0, 6.0])
    assert np.allclose(p1.motion_mm, p2.motion_mm) and np.allclose(p1.motion_hi_mm, p2.motion_hi_mm)
    assert (p1.motion_lo_mm < p1.motion_mm).all() and (p1.motion_mm < p1.motion_hi_mm).all()


@pytest.mark.parametrize("damage", ["missing-weights", "garbage-weights", "forged-size", "wrong-shape", "bad-json",
                                    "wrong-schema"])
def test_corrupt_model_files_are_clear_errors(trained, tmp_path, damage):
    model, _ = trained
    d = model.save(tmp_path / "m")
    if damage == "missing-weights":
        (d / "weights.npz").unlink()
    elif damage == "garbage-weights":
        (d / "weights.npz").write_bytes(b"not an archive")
    elif damage == "forged-size":  # an array whose size is far beyond what the configuration needs
        np.savez(d / "weights.npz", **{**model.weights.state(), "out.bias": np.zeros((4, 1, 10**6), np.float32)})
    elif damage == "wrong-shape":
        np.savez(d / "weights.npz", **{**model.weights.state(), "out.bias": np.zeros((1, 1, 1), np.float32)})
    elif damage == "bad-json":
        (d / "surrogate.json").write_text("{oops")
    else:
        meta = json.loads((d / "surrogate.json").read_text())
        meta["schema_version"] = 99
        (d / "surrogate.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=str(d)):
        Surrogate.load(d)


def test_numpy_prediction_equals_pytorch_and_needs_no_torch(trained, tmp_path):
    """The saved ensemble predicts in NumPy; PyTorch's forward pass of the same weights gives every output,
    intervals included, to float32 rounding; a model saved as a PyTorch state dict (``weights.pt``) still loads;
    and a prediction in a fresh process never imports PyTorch."""
    import subprocess
    import sys

    import torch

    from surrogate.network import torch_evaluated

    model, _ = trained
    params = [PhantomParams(skin_modulus_mpa=float(e), offset_mm=float(o)) for e in (0.1, 0.5, 2.0) for o in (0.0, 2.0, 4.0)]
    a, b = model.predict(params, 4.0), torch_evaluated(model).predict(params, 4.0)
    for name in ("motion_mm", "motion_lo_mm", "motion_hi_mm", "u_mm", "u_lo_mm", "u_hi_mm", "v_mm", "v_lo_mm", "v_hi_mm",
                 "force_n", "force_lo_n", "force_hi_n"):
        x, y = getattr(a, name), getattr(b, name)
        scale = np.maximum(np.abs(y), np.sqrt(np.mean(y**2)))  # as scripts/bench_startup.py measures it
        assert (np.abs(x - y) <= 1e-5 * scale).all(), name
    d = model.save(tmp_path / "m")
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "surrogate.json").write_bytes((d / "surrogate.json").read_bytes())
    torch.save({k: torch.from_numpy(v) for k, v in model.weights.state().items()}, legacy / "weights.pt")
    assert np.array_equal(Surrogate.load(legacy).predict(params, 4.0).motion_mm, a.motion_mm)
    code = ("import sys; from surrogate.model import Surrogate; from fem.params import PhantomParams; "
            f"m = Surrogate.load({str(d)!r}); m.predict(PhantomParams(), 6.0); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_a_save_replaces_the_whole_model_directory(trained, tmp_path):
    model, _ = trained
    d = model.save(tmp_path / "m")
    (d / "stray.txt").write_text("left by hand")
    model.save(d)
    assert sorted(p.name for p in d.iterdir()) == ["surrogate.json", "weights.npz"]
    assert [p.name for p in tmp_path.iterdir()] == ["m"]  # no temporary or old directory left beside it


def test_extrapolation_is_flagged_with_reasons(trained):
    model, _ = trained
    inside = model.predict(PhantomParams(), 4.0)
    assert not inside.extrapolating[0]
    outside = model.predict([PhantomParams(skin_modulus_mpa=20.0), PhantomParams(geometry="hemisphere"),
                             PhantomParams(poisson_ratio=0.45)], 4.0)
    assert outside.extrapolating.all()
    assert outside.reasons[0][0].startswith("skin modulus 20 MPa is outside the trained range 0.05")
    assert "geometry hemisphere: this case was not in the model's training data" in outside.reasons[1]
    assert outside.reasons[2] == ["Poisson ratio 0.45, but the model was trained at 0.3 only"]
    with pytest.raises(ValueError, match="indentation_mm"):
        model.predict(PhantomParams(), -1.0)


def test_too_few_runs_and_nans_are_refused():
    with pytest.raises(ValueError, match=f"at least {MIN_RUNS}"):
        from_tables([synthetic_table(5, 3)], ["tiny"])
    t = synthetic_table(30, 4)
    t.loc[3, "target_motion_mm"] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        from_tables([t], ["with-nan"])


def test_conformal_quantile_is_the_finite_sample_one():
    scores = np.arange(1, 101, dtype=float)[:, None]
    assert conformal_quantile(scores, 0.9)[0] == 91.0  # ceil(101 * 0.9) = 91st smallest


def _store_synthetic(root, name, n_runs, seed):
    from sampling.store import ResultStore

    store = ResultStore(root / name)
    store.ensure_manifest({"design": "synthetic", "n": n_runs, "seed": seed})
    table = synthetic_table(n_runs, seed)
    table["model_version"] = "synthetic"
    for _, rows in table.groupby("key"):
        store.record(rows.reset_index(drop=True))
    store.compact()


def test_training_is_an_mlflow_run_and_the_champion_moves_only_when_beaten(tmp_path, monkeypatch, capsys):
    from mlflow.tracking import MlflowClient

    from planner.cli import main

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    _store_synthetic(tmp_path / "c", "syn_train", 80, 11)
    _store_synthetic(tmp_path / "c", "syn_test", 25, 12)
    common = ["train", "--campaign", "syn_train", "--test-campaign", "syn_test", "--root", str(tmp_path / "c"),
              "--members", "3", "--width", "32", "--depth", "2", "--threads", "1", "--json"]
    assert main([*common, "--epochs", "300", "--out", str(tmp_path / "good")]) == 0
    good = json.loads(capsys.readouterr().out)
    assert main([*common, "--epochs", "2", "--patience", "1", "--bootstrap", "--out", str(tmp_path / "bad")]) == 0
    bad = json.loads(capsys.readouterr().out)
    assert good["mlflow"]["promoted"] and not bad["mlflow"]["promoted"]

    client = MlflowClient(tracking_uri=uri)
    champion = client.get_model_version_by_alias("target-motion", "champion")
    assert champion.version == good["mlflow"]["version"]
    run = client.get_run(good["mlflow"]["run_id"])
    assert run.data.params["campaigns"] == "syn_train" and run.data.params["seed"] == "0"
    assert run.data.params["bootstrap"] == "False" and client.get_run(bad["mlflow"]["run_id"]).data.params["bootstrap"] == "True"
    assert Surrogate.load(tmp_path / "bad" / "model").meta["train_config"]["bootstrap"] is True
    assert len(client.get_metric_history(run.info.run_id, "val_loss")) == good["epochs"]
    assert run.data.metrics["test_p95_rel_error"] == pytest.approx(good["test"]["p95_rel_error"])
    figures = {a.path for a in client.list_artifacts(run.info.run_id, "figures")}
    assert figures == {"figures/residuals.png", "figures/error_vs_inputs.png", "figures/coverage.png"}
    import mlflow

    mlflow.set_tracking_uri(uri)
    pyfunc = mlflow.pyfunc.load_model("models:/target-motion@champion")
    from surrogate.mlflow_model import example_input

    out = pyfunc.predict(example_input())
    assert (out["motion_mm"] > 0).all() and "extrapolating" in out
    assert main(["evaluate", "--model", "registry", "--campaign", "syn_test", "--root", str(tmp_path / "c"), "--json"]) == 0
    evaluated = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert evaluated["overall"]["p95_rel_error"] == pytest.approx(good["test"]["p95_rel_error"], rel=1e-5)
    mlflow.set_tracking_uri(None)


def test_sobol_through_the_surrogate_ranks_the_synthetic_drivers(trained, tmp_path, capsys):
    from planner.cli import main

    model, _ = trained
    model.save(tmp_path / "m")
    assert main(["sobol", "--model", "surrogate", "--surrogate", str(tmp_path / "m"), "--n", "1024", "--depths", "3", "6",
                 "--out", str(tmp_path / "out"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    t = pd.DataFrame(doc["indices"])
    assert set(t["depth_mm"]) == {3.0, 6.0} and doc["timing"]["evaluations"] == 1024 * 8 * 2
    at6 = t[t["depth_mm"] == 6.0].set_index("parameter")
    # The synthetic response depends on skin modulus, depth and thickness only.
    assert set(at6["ST"].nlargest(3).index) == {"skin_modulus_mpa", "target_depth_mm", "skin_thickness_mm"}
    assert at6.loc[["target_modulus_mpa", "target_diameter_mm", "offset_mm"], "ST"].max() < 0.02
    table = pd.read_csv(tmp_path / "out" / "sobol_surrogate_cube_full_N1024_s0.csv")
    assert set(table["N"]) == {64, 256, 1024}


def test_sobol_with_friction_among_the_inputs_finds_it_in_the_lateral_motion(planning_model_dir, tmp_path, capsys):
    """The planning fixture's synthetic truth: partial support pushes the target sideways by an amount that falls
    with friction and grows with the freed fraction; the axial motion knows neither."""
    from planner.cli import main

    base = ["sobol", "--model", "surrogate", "--surrogate", str(planning_model_dir), "--n", "512", "--depths", "6",
            "--support", "partial", "--range", "config.friction=0:1.2", "--range", "support_removed_fraction=0.35:0.65",
            "--range", "offset_mm=-3:3", "--out", str(tmp_path), "--json"]
    ranked = {}
    for output in ("lateral", "axial"):
        assert main(base + ["--output", output]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["extrapolating_points"] < 0.05 * 512 * 11  # Table I's corners, just past the synthetic training box
        ranked[output] = pd.DataFrame(doc["indices"]).set_index("parameter")["ST"]
    assert ranked["lateral"].idxmax() == "config.friction" and ranked["lateral"]["support_removed_fraction"] > 0.05
    assert ranked["axial"]["config.friction"] < 0.02
    assert (tmp_path / "sobol_surrogate_cube_partial_N512_s0_lateral_friction_support_removed_fraction_offset_mm.csv").exists()
    assert main(base[:-5] + ["--range", "config.mesh_refinement=1:2", "--out", str(tmp_path)]) == 2
    assert "config.mesh_refinement" in capsys.readouterr().err


def test_sobol_through_a_space_the_surrogate_cannot_see_is_refused():
    from sampling.space import Dimension, table_i

    space = table_i().with_dimension(Dimension("config.friction", 0.0, 0.5))
    with pytest.raises(ValueError, match="config.friction"):
        space.phantom_columns(space.from_unit(np.full((2, space.d), 0.5)))


def _one_side_noisier(table, seed):
    """Motion with 3 % multiplicative noise on the negative side of the axis and none added on the positive."""
    rng = np.random.default_rng(seed)
    t = table.copy()
    neg = t["offset_mm"] < 0
    t.loc[neg, "target_motion_mm"] *= np.exp(0.03 * rng.standard_normal(int(neg.sum())))
    return t


def test_conformal_cells_per_side_of_the_axis_cover_each_side():
    from surrogate.train import calibrate

    both = (-5.0, 5.0)
    model, _ = train(from_tables([synthetic_table(120, 21, offset=both)], ["train"]),
                     TrainConfig(members=3, width=32, depth=2, max_epochs=150, patience=40, threads=1))
    cal = from_tables([_one_side_noisier(synthetic_table(200, 22, offset=both), 1)], ["cal"], features=model.features)
    calibrate(model, cal, np.ones(cal.X.shape[0], dtype=bool), 0.9)
    sides = model.meta["conformal_q_sides"]["cube_full"]
    j = model.meta["targets"].index("log_motion_per_mm")
    assert all(n[j] > 2 * p[j] for n, p in zip(sides["negative"], sides["positive"]))
    test = {"test": _one_side_noisier(synthetic_table(200, 23, offset=both), 2)}

    def coverage(m):
        p = evaluate(m, test)[1]
        return p[p["offset_mm"] < 0]["covered"].mean(), p[p["offset_mm"] >= 0]["covered"].mean()

    neg, pos = coverage(model)
    assert 0.82 <= neg <= 0.97 and 0.82 <= pos <= 0.97
    model.meta.pop("conformal_q_sides")  # one quantile for both sides: each side is wrong in its own way
    pooled_neg, pooled_pos = coverage(model)
    assert pooled_neg < min(0.85, neg - 0.04) and pooled_pos > pos + 0.02


def test_fit_only_campaigns_only_train_and_leave_the_split_of_the_others_alone(tmp_path, capsys):
    """Runs a model picked (a refinement) are exchangeable with nothing: they must never calibrate the interval
    or stop the training early; adding them leaves the base's validation and calibration runs as they were."""
    import copy

    from planner.cli import main
    from sampling.store import ResultStore
    from surrogate.dataset import split_runs
    from surrogate.pipeline import training_split
    from surrogate.train import calibrate

    base, picked = synthetic_table(40, 31), synthetic_table(12, 32)
    alone = from_tables([base], ["base"])
    data = from_tables([base, picked], ["base", "picked"], fit_only=["picked"])
    assert data.fit_only_campaigns == ("picked",) and alone.fit_only is None
    marked = np.isin(data.run, picked["key"].unique())
    assert (data.fit_only == marked).all() and marked.any()
    tr, va, ca = split_runs(data.run, (0.75, 0.1, 0.15), 4, data.fit_only)
    assert tr[marked].all() and not (va | ca)[marked].any()
    tr0, va0, ca0 = split_runs(alone.run, (0.75, 0.1, 0.15), 4)
    assert set(data.run[va]) == set(alone.run[va0]) and set(data.run[ca]) == set(alone.run[ca0])
    # Without the mark the picked runs are split with the rest, and the base's split changes.
    tr1, va1, ca1 = split_runs(data.run, (0.75, 0.1, 0.15), 4)
    assert (va1 | ca1)[marked].any()
    with pytest.raises(ValueError, match="--fit-only: nope is not one of the training campaigns"):
        from_tables([base], ["base"], fit_only=["nope"])
    twice = from_tables([base, base], ["a", "b"], fit_only=["b"])
    with pytest.raises(ValueError, match="both in a fit-only campaign and in another"):
        split_runs(twice.run, (0.75, 0.1, 0.15), 0, twice.fit_only)

    # Through the CLI: a campaign of design "refine" is fit-only without being named; --fit-only names others;
    # the split seed is the model's, and the saved model rebuilds its split.
    root = tmp_path / "c"
    for name, n, seed in (("syn_base", 40, 31), ("syn_more", 12, 33), ("syn_test", 15, 34)):
        _store_synthetic(root, name, n, seed)
    _store_synthetic(root, "syn_picked", 12, 32)
    manifest = ResultStore(root / "syn_picked").manifest()
    (root / "syn_picked" / "manifest.json").write_text(json.dumps(manifest | {"design": "refine"}))
    splits = []
    for seed in (1, 2):
        out = tmp_path / f"m{seed}"
        assert main(["train", "--campaign", "syn_base", "--campaign", "syn_picked", "--campaign", "syn_more", "--fit-only", "syn_more",
                     "--test-campaign", "syn_test", "--root", str(root), "--members", "2", "--width", "16", "--depth", "1",
                     "--epochs", "5", "--patience", "5", "--threads", "1", "--seed", str(seed), "--split-seed", "9",
                     "--no-mlflow", "--out", str(out), "--json"]) == 0
        capsys.readouterr()
        model = Surrogate.load(out / "model")
        assert model.meta["fit_only_campaigns"] == ["syn_picked", "syn_more"]
        assert model.meta["train_config"]["split_seed"] == 9 and model.meta["train_config"]["seed"] == seed
        _, rebuilt, (tr, va, ca) = training_split(model, root)
        assert not (va | ca)[rebuilt.fit_only].any() and rebuilt.fit_only.sum() == 240
        # The rebuilt calibration rows are the training's own: calibrated on them anew, the same quantiles.
        again = Surrogate(model.weights, copy.deepcopy(model.meta))
        calibrate(again, rebuilt, ca, float(model.meta["level"]))
        assert again.meta["conformal_q"] == model.meta["conformal_q"]
        splits.append((set(rebuilt.run[va]), set(rebuilt.run[ca])))
    assert splits[0] == splits[1]  # one split seed: the same validation and calibration runs whatever the seed


def test_bootstrap_members_resample_runs_and_disagree_more_than_initialisations_alone():
    """Bagging: each member weighs each run by how often its resample drew it (a run's rows alike), and the
    members, seeing different runs, disagree more than members that differ by their initialisation only."""
    from surrogate.train import bootstrap_weights

    runs = np.repeat(np.array(["a", "b", "c", "d", "e", "f"]), 4)  # 6 runs of 4 depths
    w = bootstrap_weights(runs, 5, seed=3).numpy()
    assert w.shape == (5, 24)
    for member in w:
        per_run = member.reshape(6, 4)
        assert (per_run == per_run[:, :1]).all()  # a run's depths move together
        assert per_run[:, 0].sum() == 6  # a resample of 6 runs
    assert len({tuple(m) for m in w}) > 1 and (w == 0).any()  # members differ; some runs are left out
    assert np.array_equal(w, bootstrap_weights(runs, 5, seed=3).numpy())

    data = from_tables([synthetic_table(120, 1)], ["synthetic"])
    test = from_tables([synthetic_table(40, 2)], ["t"])
    spreads = {}
    for bagged in (False, True):
        model, _ = train(data, TrainConfig(members=4, width=64, depth=2, max_epochs=300, patience=60, threads=1, bootstrap=bagged))
        assert model.meta["train_config"]["bootstrap"] is bagged
        spreads[bagged] = np.median(model.mean_and_spread(test.X)[1], axis=0)
    # Measured in this setting: 1.45-1.77x wider per output, 1.66x on average.
    assert np.mean(spreads[True] / spreads[False]) > 1.25


def test_epoch_losses_reach_mlflow_while_training_runs(tmp_path, monkeypatch):
    """The training's MLflow run is open before the first epoch and its losses arrive in batches as it goes,
    so a long training can be watched in the MLflow UI."""
    from mlflow.tracking import MlflowClient

    from surrogate.registry import end_training_run, start_training_run

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    run_id, log_epoch = start_training_run({"purpose": "test"})
    for epoch in range(60):
        log_epoch(epoch, 1.0 / (epoch + 1), 2.0 / (epoch + 1))
    seen = len(MlflowClient(tracking_uri=uri).get_metric_history(run_id, "val_loss"))
    assert seen == 50  # two batches of 25 epochs are in while the last 10 wait for the next batch
    log_epoch.flush()
    end_training_run(run_id, "FINISHED")
    client = MlflowClient(tracking_uri=uri)
    assert len(client.get_metric_history(run_id, "val_loss")) == 60 and client.get_run(run_id).info.status == "FINISHED"


def test_friction_and_entry_are_features_when_the_data_vary_them(trained):
    """Stored friction is text (a coefficient or 'bonded'); a model trained at one friction and entry records
    them as fixed, and a query at another is refused in the user's terms."""
    from surrogate.features import BONDED_AS, DEFAULT_FRICTION, feature_columns, friction_values

    assert friction_values(["0.3", "bonded", None, 0.2]).tolist() == [0.3, BONDED_AS, DEFAULT_FRICTION, 0.2]
    cols = {c: np.array([v]) for c, v in PhantomParams(entry_mm=2.0).to_dict().items() if c != "schema_version"}
    cols["indentation_mm"] = np.array([6.0])
    f = feature_columns(cols)
    assert f["entry_mm"].tolist() == [2.0] and f["friction"].tolist() == [DEFAULT_FRICTION]
    model, _ = trained
    assert model.meta["fixed"]["friction"] == DEFAULT_FRICTION and model.meta["fixed"]["entry_mm"] == 0.0
    cols["entry_mm"], cols["friction"] = np.array([0.0]), np.array(["0.3"])
    p = model.predict_columns(cols)
    assert p.extrapolating[0]
    assert "indentor/skin friction coefficient 0.3, but the model was trained at 0.1 only" in p.reasons[0]


def test_a_save_without_an_atomic_exchange_still_leaves_a_loadable_model(trained, tmp_path, monkeypatch):
    """Where the system cannot swap two directories at once, a save renames the old model aside first; a crash
    between the renames leaves it there, and the next load puts it back."""
    import surrogate.model as sm

    model, _ = trained
    d = model.save(tmp_path / "m")
    monkeypatch.setattr(sm, "_exchange", lambda a, b: False)
    model.save(d)
    assert Surrogate.load(d).meta["data_hash"] == model.meta["data_hash"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]
    # A crash after the first rename: the old model is aside and the directory absent.
    aside = tmp_path / ".m.old.999.x"
    d.rename(aside)
    assert Surrogate.load(d).meta["data_hash"] == model.meta["data_hash"] and not aside.exists()
