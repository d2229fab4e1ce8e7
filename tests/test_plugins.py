"""Effects outside the package: discovered through entry points, listed, keyed, checked, and the worked
example (``examples/plugins/graded_gel``) installed from its own directory, touching no file of the package."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

import fem.effects as effects
from fem.effects import BUILT_IN, DiagnosisGrid, Effect, Parameter, registry
from fem.params import ModelConfig, PhantomParams
from sampling.store import run_key

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "plugins" / "graded_gel"
CLI = str(Path(sys.executable).with_name("targetmotion"))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The example plug-in installed with pip into a directory of its own (built from a copy of its source,
    so that the build leaves nothing in the checkout)."""
    root = tmp_path_factory.mktemp("plugin")
    src = shutil.copytree(EXAMPLE, root / "src", ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target",
                    str(root / "site"), str(src)], check=True, capture_output=True, timeout=300)
    return root / "site"


@pytest.fixture
def with_plugin(installed, monkeypatch):
    monkeypatch.syspath_prepend(str(installed))
    monkeypatch.setattr(effects, "_REGISTRY", None)
    yield
    effects._REGISTRY = None


def _effects_json(env_path: str | None, tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if env_path:
        env["PYTHONPATH"] = env_path
    out = subprocess.run([CLI, "effects", "--json"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return {e["name"]: e for e in json.loads(out.stdout)["effects"]}


def test_the_installed_plugin_is_listed_like_a_built_in(installed, tmp_path):
    listed = _effects_json(str(installed), tmp_path)
    gel = listed["graded_gel"]
    assert (gel["source"], gel["version"]) == ("targetmotion-graded-gel", "0.2.0")
    assert gel["parameters"][0]["name"] == "gradient_per_mm" and gel["diagnosis"]["parameter"] == "gradient_per_mm"
    assert set(BUILT_IN) < set(listed)
    assert "graded_gel" not in _effects_json(None, tmp_path)  # not installed: not there
    assert list(tmp_path.iterdir()) == []


def test_the_plugin_is_a_diagnosis_candidate_and_keys_its_runs(with_plugin):
    from validation.diagnose import candidates

    assert "graded_gel" in registry() and "graded_gel" in candidates()
    config = ModelConfig(effects=[{"name": "graded_gel", "params": {"gradient_per_mm": 0.02}}])
    key = run_key(PhantomParams(), config)
    cls = registry()["graded_gel"]
    old = cls.version
    try:
        cls.version = "9.9.9"  # a new release of the plug-in: its runs are new runs
        assert run_key(PhantomParams(), config) != key
    finally:
        cls.version = old
    # Built-ins are keyed as they always were (the keys of the code before plug-ins existed, so that stored
    # campaigns resume).
    assert run_key(PhantomParams(), ModelConfig(effects=[{"name": "gravity"}])) == "622ba565e0a71d4a8f88"
    bonded = ModelConfig(effects=[{"name": "rupture", "params": {"threshold_n": 0.4}}], friction="bonded")
    assert run_key(PhantomParams(geometry="hemisphere"), bonded) == "7e1fba11d901839cfc44"


def test_the_plugins_own_verification_passes(installed):
    env = {**os.environ, "PYTHONPATH": str(installed)}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(EXAMPLE / "tests")],
                         env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-3000:]
    assert "3 passed" in out.stdout


def test_the_plugin_runs_through_simulate(installed, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(installed)}
    out = subprocess.run([CLI, "simulate", "--effect", "graded_gel:gradient_per_mm=0.05", "--mesh-refinement", "0.3",
                          "--json"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    bad = subprocess.run([CLI, "simulate", "--effect", "graded_gel:gradient_per_mm=0.5"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "gradient_per_mm" in bad.stderr and "0.5" in bad.stderr and "Traceback" not in bad.stderr


class _NoApply(Effect):
    name = "no_apply"
    description = "declares everything but apply"


class _Fine(Effect):
    name = "fine"
    description = "a well-declared effect"
    parameters = (Parameter(name="k", unit="1", description="a number", default=1.0, baseline=0.0, low=0.0, high=2.0),)
    diagnosis = DiagnosisGrid(parameter="k", values=(0.5, 1.0))

    @classmethod
    def apply(cls, physics, values):  # noqa: ANN001, ANN206
        return physics


class _BadGrid(_Fine):
    name = "bad_grid"
    diagnosis = DiagnosisGrid(parameter="q", values=(1.0,))


class _BadReveal(_Fine):
    name = "bad_reveal"
    revealed_by = ("ultrasound",)


def _fake_points(monkeypatch, **targets) -> None:
    eps = [EntryPoint(name, f"{__name__}:{target}", effects.ENTRY_POINT_GROUP) for name, target in targets.items()]
    monkeypatch.setattr(effects, "entry_points", lambda group: eps if group == effects.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(effects, "_REGISTRY", None)


@pytest.mark.parametrize("targets, message", [
    ({"fine": "_Fine"}, None),
    ({"fine": "_Missing"}, "cannot be loaded: AttributeError"),
    ({"fine": "Path"}, "expected a subclass of fem.effects.Effect"),
    ({"other": "_Fine"}, "the class's name is 'fine'"),
    ({"gravity": "_Gravity"}, "'gravity' is already an effect (built-in)"),
    ({"no_apply": "_NoApply"}, "apply is not implemented"),
    ({"bad_grid": "_BadGrid"}, "diagnosis.parameter 'q' is not one of its parameters (k)"),
    ({"bad_reveal": "_BadReveal"}, "revealed_by 'ultrasound'; allowed:"),
    ({"not_a_tuple": "_NotATuple"}, "parameters must be a tuple of fem.effects.Parameter"),
    ({"no_apply_mixed": "_NoApplyMixed"}, "apply is not implemented"),
    ({"bad_fixed": "_BadFixed"}, "diagnosis.fixed names 'mode', not one of its parameters"),
])
def test_a_plugin_is_checked_when_it_is_found(monkeypatch, targets, message):
    _fake_points(monkeypatch, **targets)
    try:
        if message is None:
            assert registry()["fine"].version == "unknown" and registry()["fine"].source == __name__
            return
        with pytest.raises(ValueError, match="effect plug-in") as err:
            registry()
        assert message in str(err.value) and effects.ENTRY_POINT_GROUP in str(err.value)
    finally:
        effects._REGISTRY = None


class _Gravity(_Fine):
    name = "gravity"


class _NotATuple(_Fine):
    name = "not_a_tuple"
    parameters = _Fine.parameters[0]


class _Mixin:
    pass


class _NoApplyMixed(Effect, _Mixin):
    name = "no_apply_mixed"
    description = "no apply, behind a mixin"


class _BadFixed(_Fine):
    name = "bad_fixed"
    diagnosis = DiagnosisGrid(parameter="k", values=(1.0,), fixed={"mode": "x"})


def test_a_broken_plugin_does_not_stop_the_built_ins(monkeypatch):
    _fake_points(monkeypatch, fine="_Missing")
    try:
        config = ModelConfig(effects=[{"name": "gravity"}])  # looked up without the plug-ins' discovery
        assert run_key(PhantomParams(), config) == "622ba565e0a71d4a8f88"
        with pytest.raises(ValueError, match="effect plug-in 'fine'"):
            ModelConfig(effects=[{"name": "fine"}])
    finally:
        effects._REGISTRY = None


def test_parameters_are_keyword_only_and_checked():
    with pytest.raises(TypeError):
        Parameter("k", "1", "a number", 1.0, 0.0, 0.0, 2.0)  # noqa: the positional form is gone
    with pytest.raises(TypeError, match="default 3.0 outside its bounds"):
        Parameter(name="k", unit="1", description="", default=3.0, baseline=0.0, low=0.0, high=2.0)
    with pytest.raises(TypeError, match="needs bounds"):
        Parameter(name="k", unit="1", description="", default=1.0, baseline=0.0)
    with pytest.raises(TypeError, match="not one of its choices"):
        Parameter(name="m", unit="", description="", default="x", baseline="y", choices=("x",))


def test_every_built_in_is_well_declared_and_the_conflict_hook_speaks():
    assert all(not e.declaration_problems() for e in BUILT_IN.values())
    assert BUILT_IN["viscoelastic"].cost == "stepped" and BUILT_IN["large_deformation"].cost == "nonlinear"
    with pytest.raises(ValueError, match="friction 0.3 and the 'contact_friction' effect both set the contact law"):
        ModelConfig(friction=0.3, effects=[{"name": "contact_friction"}])


PLUGIN_TRUTH = Path(__file__).resolve().parents[1] / "runs" / "cache" / "plugin_truth"
"""The committed fine-mesh FE runs behind the graded-gel measurement files (``python
scripts/plugin_diagnosis.py`` makes them; a missing one is run into the test's copy)."""
PLUGIN_DIAGNOSE = Path(__file__).resolve().parents[1] / "runs" / "cache" / "plugin_diagnose"
"""The committed diagnosis-mesh FE runs the graded-gel diagnoses ask for (``python scripts/plugin_diagnosis.py``
fills it)."""


@pytest.mark.slow
def test_diagnose_finds_the_plugins_effect_and_the_error_falls(with_plugin, tmp_path):
    """Data with the graded gel hidden (fine-mesh truth, perturbed phantoms, three repeats, as the battery
    makes its files), three seeds: the built-in library cannot explain it; with the plug-in installed
    diagnose names it first with an interval that covers the truth, and the applied fit halves the held-out
    error."""
    from fem.params import EffectSpec
    from validation.diagnose import candidates, diagnose
    from validation.synthetic import Truth, measurements

    truth_store = shutil.copytree(PLUGIN_TRUTH, tmp_path / "truth")
    # The model side's FE grids, committed as the batteries' are (from empty they cost CI tens of minutes); a
    # run the copy lacks is run into it.
    diag_store = shutil.copytree(PLUGIN_DIAGNOSE, tmp_path / "diagnose")
    built_in = [n for n in candidates() if n in BUILT_IN]
    assert "graded_gel" in candidates() and "graded_gel" not in built_in
    gradient = 0.03
    for seed in (1, 2, 3):
        df = measurements(Truth(EffectSpec("graded_gel", {"gradient_per_mm": gradient}), seed), truth_store)
        without = diagnose(df, ModelConfig(), effects=built_in, cache=diag_store)
        assert without.outcome == "not_in_library", (seed, without.message)
        d = diagnose(df, ModelConfig(), cache=diag_store)
        top = d.ranking[0]
        assert d.outcome == "missing" and top.name == "graded_gel", (seed, d.message)
        assert top.interval[0] <= gradient <= top.interval[1], (seed, top.best, top.interval)
        assert top.interval[1] - top.interval[0] < 0.3 * gradient, (seed, top.interval)  # and still says something
        assert top.heldout_rms_z <= 0.5 * d.baseline_heldout_rms_z, (seed, d.message)
        applied = d.best_config()
        assert [e.name for e in applied.effects] == ["graded_gel"]
        assert applied.effects[0].params["gradient_per_mm"] == pytest.approx(top.best)
