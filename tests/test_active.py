"""Active learning: the batch picks, and ``campaign refine`` end to end on real (coarse) FE runs."""

import json

import numpy as np
import pytest

from surrogate.active import ball_radius, pick_batch, pick_covering


def test_pick_batch_takes_the_most_uncertain_first_and_spreads_out():
    rng = np.random.default_rng(0)
    unit = rng.uniform(size=(400, 2))
    hot = np.array([[0.1, 0.1], [0.9, 0.9]])
    # Two uncertain corners, the first a little more so: a batch of 2 must visit both, not pile on one.
    score = 1.0 + 2.0 * np.exp(-np.sum((unit - hot[0]) ** 2, axis=1) / 0.01) + 1.9 * np.exp(-np.sum((unit - hot[1]) ** 2, axis=1) / 0.01)
    picks = pick_batch(unit, score, 2)
    assert picks[0] == np.argmax(score)
    assert np.linalg.norm(unit[picks[0]] - hot[0]) < 0.1 and np.linalg.norm(unit[picks[1]] - hot[1]) < 0.1
    assert len(set(pick_batch(unit, score, 50).tolist())) == 50
    with pytest.raises(ValueError, match="--pool"):
        pick_batch(unit, score, 401)


def test_pick_covering_weighs_the_uncertain_region_not_its_peak():
    from scipy.stats import qmc

    unit = qmc.Sobol(2, scramble=True, rng=0).random(1024)
    bump = np.exp(-np.sum((unit - 0.5) ** 2, axis=1) / 0.02)
    sliver = unit[:, 0] < 0.02  # a thin layer on a face, more uncertain than the bump's top but holding little of the space
    score = 0.1 + bump + 1.5 * sliver
    assert sliver[pick_batch(unit, score, 1)[0]]  # the peak rule goes to the face
    radius = ball_radius(20, 2)
    picks = pick_covering(unit, score, 10, radius)
    assert np.linalg.norm(unit[picks[0]] - 0.5) < 0.1  # the covering rule to the region
    assert sliver[picks].sum() < sliver[pick_batch(unit, score, 10)].sum()  # fewer onto the face than the peaks
    gaps = np.linalg.norm(unit[picks][:, None] - unit[picks][None], axis=2)[np.triu_indices(10, 1)]
    assert gaps.min() > 0.5 * radius  # a pick covers its neighbourhood: the batch spreads out
    # Separate blocks (spaces) do not cover each other: the same pool twice gets the same first pick in each.
    both = pick_covering(np.vstack([unit, unit]), np.concatenate([score, score]), 2, radius, block=np.repeat([0, 1], 1024))
    assert sorted(both % 1024) == [picks[0], picks[0]] and len({b // 1024 for b in both}) == 2
    assert ball_radius(1, 2) == pytest.approx(1 / np.sqrt(np.pi))
    with pytest.raises(ValueError, match="--pool"):
        pick_covering(unit, score, 1025, radius)


def test_mixed_rule_sends_every_other_pick_to_the_largest_remaining_variance():
    from scipy.stats import qmc

    unit = qmc.Sobol(2, scramble=True, rng=0).random(1024)
    bump = np.exp(-np.sum((unit - 0.5) ** 2, axis=1) / 0.02)
    sliver = unit[:, 0] < 0.02
    score = 0.1 + bump + 1.5 * sliver
    radius = ball_radius(20, 2)
    covering = pick_covering(unit, score, 10, radius)
    mixed = pick_covering(unit, score, 10, radius, minimax_every=2)
    assert mixed[0] == covering[0]  # the first pick is the covering rule's
    assert sliver[mixed[1::2]].all() and sliver[mixed].sum() > sliver[covering].sum()  # the minimax picks: the face
    # Written out: a pick's covariance update applies to the next, whichever criterion picked it.
    r = np.sqrt(3) * np.linalg.norm(unit[:, None] - unit[None], axis=2) / radius
    C = score[:, None] * score[None, :] * (1 + r) * np.exp(-r)
    nugget, expected = 1e-6 * score.max() ** 2, []
    for i in range(10):
        gain = np.diag(C).copy() if i % 2 else np.sum(C**2, axis=0) / (np.diag(C) + nugget)
        gain[expected] = -np.inf
        j = int(np.argmax(gain))
        C = C - np.outer(C[:, j], C[:, j]) / (C[j, j] + nugget)
        expected.append(j)
    assert mixed.tolist() == expected
    assert pick_covering(unit, score, 1, radius, minimax_every=2).tolist() == covering[:1].tolist()  # n < 2: no minimax pick
    with pytest.raises(ValueError, match="minimax_every: got -1"):
        pick_covering(unit, score, 2, radius, minimax_every=-1)


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """A small coarse-mesh Table I campaign and a test campaign, run by FE through the CLI."""
    from planner.cli import main

    root = tmp_path_factory.mktemp("campaigns")
    cfg = root / "fast.json"
    cfg.write_text(json.dumps({"mesh_refinement": 0.5, "load_steps": 3}))
    for name, design, n, seed in [("base", "sobol", 24, 5), ("test", "lhs", 6, 6)]:
        assert main(["campaign", "run", "--design", design, "--n", str(n), "--seed", str(seed), "--name", name,
                     "--config", str(cfg), "--root", str(root), "--no-mlflow", "--json"]) == 0
    return root


def test_refine_picks_where_the_ensemble_disagrees_runs_them_retrains_and_resumes(campaigns, tmp_path, monkeypatch, capsys):
    from mlflow.tracking import MlflowClient

    from planner.cli import main
    from sampling.campaign import status
    from sampling.store import ResultStore
    from surrogate.active import SCORES, depths_of, disagreement
    from surrogate.model import Surrogate
    from surrogate.pipeline import load_tables
    from surrogate.train import TrainConfig, train
    from surrogate.dataset import from_tables

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    capsys.readouterr()
    data = from_tables(list(load_tables(["base"], campaigns).values()), ["base"])
    model, _ = train(data, TrainConfig(members=3, width=32, depth=2, max_epochs=150, patience=40, threads=1))
    model.save(tmp_path / "m0")
    args = ["campaign", "refine", "--model", str(tmp_path / "m0"), "--n", "4", "--pool", "256", "--seed", "0", "--name", "ref",
            "--test-campaign", "test", "--root", str(campaigns), "--executor", "inprocess", "--no-promote",
            "--out", str(tmp_path / "m1"), "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["picked"] == 4 and out["ran"] == 4 and out["failed"] == 0
    assert out["trained_runs"] == 28 and 0 < out["test"]["median_rel_error"] < 1
    s = status(ResultStore(campaigns / "ref"))
    assert s["done"] == 4 and s["pending"] == 0 and s["design"] == "refine"
    # The picks train the new model but never validate or calibrate it (they are not drawn like the test set).
    assert Surrogate.load(out["model"]).meta["fit_only_campaigns"] == ["ref"]

    # The picks are where the model is least sure: above the pool's median spread.
    manifest = ResultStore(campaigns / "ref").manifest()
    picked = np.concatenate(manifest["scores"])
    from sampling.designs import Design
    from scipy.stats import qmc

    space = Design.from_dict(manifest["designs"][0]).space
    reduce, k = SCORES["covering"]
    assert manifest["score"] == f"{reduce} of the spread over {k} depths"
    m0, unit = Surrogate.load(tmp_path / "m0"), qmc.Sobol(space.d, scramble=True, rng=0).random(256)
    pool = disagreement(m0, space, unit, depths_of(model, k), reduce)
    assert picked.min() > np.median(pool)
    # The scores stored are those of the picked points under the covering rule's reduction over depth.
    picked_units = Design.from_dict(manifest["designs"][0]).unit
    np.testing.assert_allclose(picked, disagreement(m0, space, picked_units, depths_of(model, k), reduce), rtol=2e-5)
    # The covering rule's score integrates the spread over depth: the root mean square of each depth's spread.
    each = np.stack([disagreement(m0, space, unit, [d]) for d in depths_of(model, k)])
    # (float32 ensemble: a row's spread may differ in its last digits with the batch it is evaluated in)
    np.testing.assert_allclose(pool, np.sqrt(np.mean(each**2, axis=0)), rtol=2e-5)
    np.testing.assert_allclose(disagreement(m0, space, unit, depths_of(model, k), "max"), each.max(axis=0), rtol=2e-5)
    with pytest.raises(ValueError, match="reduce: got 'mean'"):
        disagreement(m0, space, unit, depths_of(model, k), "mean")

    # A rerun resumes the same points (nothing runs again), and the retraining is an MLflow run tagged "refine".
    assert main(args) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["ran"] == 0 and again["picked"] == 4
    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(out["mlflow"]["run_id"])
    assert run.data.tags["purpose"] == "refine" and run.data.tags["refine_campaign"] == "ref"
    assert run.data.params["campaigns"] == "base,ref"
    assert not out["mlflow"]["promoted"]

    assert main([*args[:5], "5", *args[6:]]) == 2
    assert "refinement 'ref' exists with 4 points, not 5" in capsys.readouterr().err
    assert main([*args, "--rule", "peak"]) == 2  # resuming under another rule would mislabel the picks
    assert "picked by rule 'covering', not 'peak'" in capsys.readouterr().err


def test_pick_batch_keeps_away_from_the_training_data():
    rng = np.random.default_rng(1)
    unit = rng.uniform(size=(500, 2))
    score = 1.0 + np.exp(-np.sum((unit - 0.2) ** 2, axis=1) / 0.02)  # most uncertain near (0.2, 0.2)
    free = pick_batch(unit, score, 1)
    assert np.linalg.norm(unit[free[0]] - 0.2) < 0.1
    seen = pick_batch(unit, score, 1, existing=np.array([[0.2, 0.2]]))  # a run already sits there
    assert np.linalg.norm(unit[seen[0]] - 0.2) > np.linalg.norm(unit[free[0]] - 0.2)


def test_pick_covering_refuses_a_degenerate_spread():
    unit = np.random.default_rng(0).uniform(size=(50, 2))
    for bad in (np.zeros(50), np.full(50, np.nan)):
        with pytest.raises(ValueError, match="spread"):
            pick_covering(unit, bad, 3, 0.2)


def study_script():
    """``scripts/active_learning.py`` as a module (the study's script is not part of the package)."""
    import importlib
    import sys
    from pathlib import Path

    scripts = str(Path(__file__).resolve().parents[1] / "scripts")
    if scripts not in sys.path:
        sys.path.insert(0, scripts)
    return importlib.import_module("active_learning")


def test_study_records_from_before_the_bootstrap_option_still_match():
    """scripts/active_learning.py reads a finished training back by its key: a record written before
    ``TrainConfig.bootstrap`` existed matches an unbagged training, never a bagged one."""
    import dataclasses

    from surrogate.train import TrainConfig

    fit_key = study_script().fit_key

    cfg = TrainConfig(members=5, width=64, depth=3, threads=2, split_seed=0)
    old = dataclasses.asdict(cfg)
    del old["bootstrap"]
    record = json.loads(json.dumps({"datasets": ["a", "b"], "seed": 1, "test": "t", "config": old, "fit_only": ["b"]}))
    assert fit_key(["a", "b"], ["t"], 1, cfg, ["b"]) == record
    assert fit_key(["a", "b"], ["t"], 1, dataclasses.replace(cfg, bootstrap=True), ["b"]) != record
    assert fit_key(["a", "b"], ["t", "u"], 1, cfg, ["b"])["test"] == ["t", "u"]


def test_study_pairs_the_active_arm_with_the_baselines_it_ran():
    """``scripts/active_learning.py --baselines random`` runs no LHS arm: the paired table compares with
    random points only, each replicate's seed-mean difference and ratio; with both arms, both."""

    import pandas as pd

    METRICS, paired = study_script().METRICS, study_script().paired  # noqa: N806

    rows = []
    for b in range(2):
        for arm, value in (("active", 1.0), ("random", 2.0), ("lhs", 4.0)):
            for seed, jitter in ((0, 0.0), (1, 0.2)):
                rows.append({"replicate": b, "arm": arm, "round": 1, "planned": 96, "seed": seed,
                             **{m: (value + jitter) * (b + 1) for m in METRICS}})
    both = pd.DataFrame(rows)
    only_random = both[both["arm"] != "lhs"]
    pair = paired(only_random, METRICS)
    assert list(pair["against"]) == ["random", "random"]
    assert pair["median_rel_error ratio"].tolist() == pytest.approx([1.1 / 2.1, 1.1 / 2.1])
    assert pair["median_rel_error"].tolist() == pytest.approx([-1.0, -2.0])
    assert sorted(paired(both, METRICS)["against"]) == ["lhs", "lhs", "random", "random"]


def test_study_trainings_are_read_back_from_mlflow(tmp_path, monkeypatch):
    """The study's MLflow section: each row is matched to the unbagged run with its replicate, datasets and seed
    whose logged test metrics are nearest (a retraining logs a second run; a bagged committee shares the key and is
    never taken), read back through the client from a real SQLite store; a row with no run is left out."""

    import pandas as pd
    from mlflow.tracking import MlflowClient

    METRICS, from_mlflow = study_script().METRICS, study_script().from_mlflow  # noqa: N806

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    client = MlflowClient(uri)
    exp = client.create_experiment("surrogate")

    def log(datasets, seed, value, bootstrap="False", purpose="active-learning"):
        run = client.create_run(exp, tags={"purpose": purpose, "replicate": "0", "datasets": datasets})
        client.log_param(run.info.run_id, "seed", str(seed))
        client.log_param(run.info.run_id, "bootstrap", bootstrap)
        for m in METRICS:
            client.log_metric(run.info.run_id, f"test_{m}", value)
        client.set_terminated(run.info.run_id)

    log("a", 0, 0.010)
    log("a", 0, 0.030)  # the same training redone later, by another study
    log("a", 0, 0.0101, bootstrap="True")  # a bagged committee on the same base, the row's metrics: never matched
    log("a,b", 1, 0.005)
    log("a,b", 2, 0.004, purpose="training")  # not a study's run
    table = pd.DataFrame([{"replicate": 0, "arm": "base", "round": 0, "seed": 0, "datasets": "a", **{m: 0.0101 for m in METRICS}},
                          {"replicate": 0, "arm": "active", "round": 1, "seed": 1, "datasets": "a+b", **{m: 0.005 for m in METRICS}},
                          {"replicate": 0, "arm": "active", "round": 1, "seed": 2, "datasets": "a+b", **{m: 0.004 for m in METRICS}}])
    back = from_mlflow(table)
    assert back["seed"].tolist() == [0, 1]
    assert back["median_rel_error"].tolist() == pytest.approx([0.010, 0.005])
    assert back["deviation"].tolist() == pytest.approx([1e-4, 0.0], abs=1e-12)
