"""``targetmotion diagnose`` on measurement files with a hidden effect (a first battery: coarse meshes)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from fem.effects import resolve_physics  # noqa: F401 - the registry must import
from fem.params import DEFAULT_TARGET_DEPTH_MM, EffectSpec, ModelConfig, PhantomParams
from planner.cli import main
from validation.diagnose import _loco, detectable_rms_mm, diagnose
from validation.predict import Predictor

MODEL = ModelConfig(mesh_refinement=0.35)
CASES = (("cube", "full"), ("hemisphere", "full"))
DEPTHS = (2.0, 4.0, 6.0)
NOISE_MM = 0.003
CANDIDATES = ["contact_friction", "rupture", "support_condition"]


def truth_file(path, hidden: EffectSpec | None, seed: int, cache) -> None:
    """Writes only the measurements: the truth model (this config plus ``hidden``) with noise, n = 3."""
    cfg = MODEL if hidden is None else MODEL.replaced(effects=(hidden,))
    pred = Predictor(config=cfg, kind="fe", cache=cache)
    rng = np.random.default_rng(seed)
    rows = []
    for geo, sup in CASES:
        curve, _ = pred.curve(PhantomParams(geometry=geo, support=sup, target_depth_mm=DEFAULT_TARGET_DEPTH_MM[geo]), [6.0])
        for d in DEPTHS:
            for k in (1, 2, 3):
                rows.append({"condition": f"{geo}-{sup}-{d:g}mm", "geometry": geo, "support": sup, "indentation_mm": d,
                             "repeat": k, "target_motion_mm": float(curve.at(np.array([d]))[0]) + rng.normal(0, NOISE_MM)})
    pd.DataFrame(rows).to_csv(path, index=False)


def test_leave_one_condition_out_keeps_a_conditions_times_together():
    # Two candidate values, three conditions of two points each. Value 0 fits conditions a and b, value 1 fits c.
    cond = np.array(["a", "a", "b", "b", "c", "c"])
    err = np.array([[0.0, 0.0, 0.0, 0.0, 3.0, 3.0], [2.0, 2.0, 2.0, 2.0, 0.0, 0.0]])
    # Leaving a out: b (value 0) and c disagree, the others' totals are 18 (value 0) and 16 (value 1): value 1
    # predicts a with error 2; likewise b; leaving c out picks value 0: error 3.
    assert _loco(err, err, cond) == pytest.approx(np.sqrt((4 * 4 + 2 * 9) / 6))


def test_detectable_size_is_the_80_percent_power_point():
    from scipy import stats

    u = np.full(6, 0.002)
    d = detectable_rms_mm(u, dof=6, df_pe=12)
    lam = 6 * (d / 0.002) ** 2
    power = 1 - stats.ncf.cdf(stats.f.ppf(0.95, 6, 12), 6, 12, lam)
    assert power == pytest.approx(0.8, abs=1e-6)
    assert detectable_rms_mm(u, dof=6, df_pe=12, power=0.5) < d


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("diagnose-fe")


@pytest.mark.slow
@pytest.mark.parametrize("hidden", [EffectSpec("support_condition", {"mode": "foundation", "stiffness": 3e-4}),
                                    EffectSpec("rupture", {"threshold_n": 0.45, "residual_fraction": 0.5})],
                         ids=["foundation", "rupture"])
def test_the_hidden_effect_ranks_first_and_applying_it_removes_the_error(hidden, cache, tmp_path):
    path = tmp_path / "m.csv"
    truth_file(path, hidden, seed=11, cache=cache)
    df = pd.read_csv(path)
    d = diagnose(df, MODEL, effects=CANDIDATES, cache=cache)
    assert d.outcome == "missing", d.message
    assert d.ranking[0].name == hidden.name
    assert d.ranking[0].heldout_rmse_mm <= 0.5 * d.baseline_heldout_rmse_mm  # held-out error falls by half or more
    # The listing order does not change the ranking.
    again = diagnose(df, MODEL, effects=list(reversed(CANDIDATES)), cache=cache)
    assert [s.name for s in again.ranking] == [s.name for s in d.ranking]
    fixed = d.best_config()
    assert [e.name for e in fixed.effects] == [hidden.name]


@pytest.mark.slow
def test_an_effect_outside_the_library_is_not_given_a_wrong_name(cache, tmp_path):
    path = tmp_path / "m.csv"
    truth_file(path, EffectSpec("rupture", {"threshold_n": 0.45, "residual_fraction": 0.5}), seed=11, cache=cache)
    d = diagnose(pd.read_csv(path), MODEL, effects=["contact_friction", "support_condition"], cache=cache)
    assert d.outcome == "not_in_library", d.message


@pytest.mark.slow
def test_no_hidden_effect_says_none_detectable(cache, tmp_path):
    path = tmp_path / "m.csv"
    truth_file(path, None, seed=12, cache=cache)
    d = diagnose(pd.read_csv(path), MODEL, effects=CANDIDATES, cache=cache)
    assert d.outcome == "none_detectable", d.message
    assert d.detectable_mm > 0 and "would have been detected" in d.message
    with pytest.raises(ValueError, match="no effect to apply"):
        d.best_config()


@pytest.mark.slow
def test_cli_diagnose_apply_then_compare(cache, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    path = tmp_path / "m.csv"
    truth_file(path, EffectSpec("rupture", {"threshold_n": 0.45, "residual_fraction": 0.5}), seed=13, cache=cache)
    (tmp_path / "c.json").write_text(json.dumps(MODEL.to_dict()))
    common = ["--measurements", str(path), "--cache", str(cache), "--json"]
    assert main(["compare", *common, "--config", str(tmp_path / "c.json"), "--model", "fe", "--out", str(tmp_path / "r0")]) == 0
    before = json.loads(capsys.readouterr().out)
    assert main(["diagnose", *common, "--config", str(tmp_path / "c.json"), "--effects", ",".join(CANDIDATES),
                 "--apply", str(tmp_path / "fixed.json")]) == 0
    diag = json.loads(capsys.readouterr().out)
    assert diag["outcome"] == "missing" and diag["ranking"][0]["effect"] == "rupture"
    assert main(["compare", *common, "--config", str(tmp_path / "fixed.json"), "--model", "fe", "--out", str(tmp_path / "r1"),
                 "--step", "1"]) == 0
    after = json.loads(capsys.readouterr().out)
    assert after["overall"]["rmse_mm"] < 0.5 * before["overall"]["rmse_mm"]
    assert not after["overall"]["lack_of_fit"]["significant"]
    assert main(["diagnose", "--measurements", str(path), "--effects", "warp_drive", "--no-mlflow"]) == 2
    assert "unknown warp_drive" in capsys.readouterr().err
