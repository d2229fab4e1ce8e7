"""``targetmotion simulate``'s inputs: flags derived from the records, precedence defaults < files < flags, and
bad values ending in exit code 2 with a message naming the field. Nothing here runs the FE model."""

from __future__ import annotations

import dataclasses
import json

import pytest

import fem.effects
from fem.cli import build_inputs, parse_effect
from fem.params import ModelConfig, PhantomParams
from planner.cli import build_parser, main


def parse(*argv: str):
    return build_parser().parse_args(["simulate", *argv])


def inputs(*argv: str) -> tuple[PhantomParams, ModelConfig]:
    return build_inputs(parse(*argv))


def write(path, obj) -> str:
    path.write_text(json.dumps(obj))
    return str(path)


# --- flags ---------------------------------------------------------------------------------------------


FIELDS = [f"PhantomParams.{f.name}" for f in dataclasses.fields(PhantomParams)] + [
    f"ModelConfig.{f.name}" for f in dataclasses.fields(ModelConfig) if f.name != "effects"
]


@pytest.mark.parametrize("field", FIELDS)
def test_every_scalar_field_has_a_flag(field, capsys):
    assert main(["simulate", "--help"]) == 0
    flag = "--" + field.split(".")[1].replace("_", "-")
    assert f"{flag} " in capsys.readouterr().out


def test_defaults_are_the_records_defaults():
    assert inputs() == (PhantomParams(), ModelConfig())


@pytest.mark.parametrize(
    "argv, params, config",
    [
        (["--skin-modulus-mpa", "5"], {"skin_modulus_mpa": 5.0}, {}),
        (["--geometry", "hemisphere"], {"geometry": "hemisphere", "target_depth_mm": 25.0}, {}),
        (["--support", "partial", "--support-removed-fraction", "0.3"], {"support": "partial", "support_removed_fraction": 0.3}, {}),
        (["--target-depth-mm", "15", "--offset-mm", "-2.5"], {"target_depth_mm": 15.0, "offset_mm": -2.5}, {}),
        (["--friction", "bonded"], {}, {"friction": "bonded"}),
        (["--friction", "0"], {}, {"friction": 0.0}),
        (["--indentation-mm", "4", "--load-steps", "8"], {}, {"indentation_mm": 4.0, "load_steps": 8}),
        (["--element-order", "1", "--mesh-refinement", "0.5", "--solver", "superlu"], {}, {"element_order": 1, "mesh_refinement": 0.5, "solver": "superlu"}),
    ],
    ids=["skin-modulus", "geometry", "support", "depth-offset", "bonded", "frictionless", "ramp", "discretisation"],
)
def test_flags_set_fields(argv, params, config):
    p, c = inputs(*argv)
    assert p == PhantomParams(**params)
    assert c == ModelConfig(**config)
    assert type(c.load_steps) is int and type(c.element_order) is int


# --- precedence ----------------------------------------------------------------------------------------


def test_file_overrides_defaults_and_flag_overrides_file(tmp_path):
    pfile = write(tmp_path / "p.json", {"skin_modulus_mpa": 5.0, "gel_modulus_kpa": 20.0})
    cfile = write(tmp_path / "c.json", {"friction": "bonded", "load_steps": 10})

    p, c = inputs("--params", pfile, "--config", cfile)
    assert (p.skin_modulus_mpa, p.gel_modulus_kpa, p.skin_thickness_mm) == (5.0, 20.0, 1.5)
    assert (c.friction, c.load_steps, c.indentation_mm) == ("bonded", 10, 6.0)

    p, c = inputs("--params", pfile, "--config", cfile, "--skin-modulus-mpa", "2", "--friction", "0.3")
    assert (p.skin_modulus_mpa, p.gel_modulus_kpa) == (2.0, 20.0)
    assert (c.friction, c.load_steps) == (0.3, 10)


def test_record_files_round_trip(tmp_path):
    p0 = PhantomParams(geometry="hemisphere", offset_mm=2.5)
    c0 = ModelConfig(friction=0.0, load_steps=4)
    pfile = tmp_path / "p.json"
    cfile = tmp_path / "c.json"
    pfile.write_text(p0.to_json())
    cfile.write_text(c0.to_json())
    assert inputs("--params", str(pfile), "--config", str(cfile)) == (p0, c0)


def test_previous_summary_is_accepted_as_input(tmp_path):
    """A result (or ``--json`` output) carries both records; ``--params``/``--config`` take theirs."""
    p0, c0 = PhantomParams(skin_thickness_mm=2.0), ModelConfig(indentation_mm=4.0)
    doc = write(tmp_path / "out.json", {"target_motion_mm": 0.5, "params": p0.to_dict(), "config": c0.to_dict()})
    assert inputs("--params", doc, "--config", doc) == (p0, c0)


def test_geometry_flag_takes_its_default_depth_unless_a_file_sets_one(tmp_path):
    assert inputs("--geometry", "hemisphere")[0].target_depth_mm == 25.0
    pfile = write(tmp_path / "p.json", {"target_depth_mm": 18.0})
    assert inputs("--params", pfile, "--geometry", "hemisphere")[0].target_depth_mm == 18.0


def test_effect_flags_replace_the_files_effects(tmp_path, monkeypatch):
    cfile = write(tmp_path / "c.json", {"effects": [{"name": "gravity", "params": {"density_kg_m3": 1000.0}}]})
    assert [e.name for e in inputs("--config", cfile)[1].effects] == ["gravity"]
    c = inputs("--config", cfile, "--effect", "rupture:threshold_n=2", "--effect", "contact_friction:law=bonded")[1]
    assert [(e.name, dict(e.params)) for e in c.effects] == [("rupture", {"threshold_n": 2.0}), ("contact_friction", {"law": "bonded"})]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("damage", {"name": "damage", "params": {}}),
        ("damage:", {"name": "damage", "params": {}}),
        ("damage:threshold=0.2", {"name": "damage", "params": {"threshold": 0.2}}),
        ("visco: tau = 1.5 , g=0.3", {"name": "visco", "params": {"tau": 1.5, "g": 0.3}}),
        ("c:law=bonded,k=inf", {"name": "c", "params": {"law": "bonded", "k": float("inf")}}),
    ],
    ids=["bare", "colon", "one", "spaces", "choice-and-inf"],
)
def test_parse_effect(text, expected):
    assert parse_effect(text) == expected


@pytest.mark.parametrize(
    "text, message",
    [
        (":k=1", "expected NAME"),
        ("d:k", "expected key=value"),
        ("d:k=", "parameter k: no value"),
        ("d:k=1,k=2", "'k' given twice"),
    ],
    ids=["no-name", "no-value", "empty-value", "duplicate"],
)
def test_parse_effect_rejects(text, message):
    with pytest.raises(ValueError, match="--effect"):
        parse_effect(text)
    with pytest.raises(ValueError) as info:
        parse_effect(text)
    assert message in str(info.value)


# --- bad values: exit code 2, one line naming the field ---------------------------------------------------

BAD = {
    "out-of-range": (["--skin-modulus-mpa", "100"], "PhantomParams.skin_modulus_mpa: got 100.0; allowed range [0.005, 50.0]"),
    "not-a-number": (["--skin-modulus-mpa", "abc"], "PhantomParams.skin_modulus_mpa: got 'abc'; expected a number"),
    "not-an-integer": (["--load-steps", "2.5"], "ModelConfig.load_steps: got '2.5'; expected an integer"),
    "zero-steps": (["--load-steps", "0"], "ModelConfig.load_steps: got 0; allowed range [1, 1000]"),
    "zero-indentation": (["--indentation-mm", "0"], "ModelConfig.indentation_mm: got 0.0; allowed range (0.0, 15.0]"),
    "friction-word": (["--friction", "sticky"], "ModelConfig.friction: got 'sticky'"),
    "friction-range": (["--friction", "3"], "ModelConfig.friction: got 3.0; allowed range [0.0, 2.0]"),
    "element-order": (["--element-order", "3"], "ModelConfig.element_order: got 3"),
    "geometry-choice": (["--geometry", "sphere"], "--geometry: invalid choice: 'sphere'"),
    "solver-choice": (["--solver", "mumps"], "--solver: invalid choice: 'mumps'"),
    "target-does-not-fit": (["--target-depth-mm", "3"], "PhantomParams.target_depth_mm: got 3.0"),
    "unknown-effect": (["--effect", "damage:k=1"], "ModelConfig.effects: unknown effect 'damage'"),
    "bad-effect-syntax": (["--effect", "damage:k"], "--effect damage: got 'k'; expected key=value"),
    "unknown-flag": (["--skin-modulus", "5"], "unrecognized arguments: --skin-modulus"),
}


@pytest.mark.parametrize("argv, message", BAD.values(), ids=BAD.keys())
def test_bad_flag_exits_2_naming_the_field(argv, message, capsys):
    assert main(["simulate", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("targetmotion: error: ")
    assert message in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


FILES = {
    "unknown-field": ({"skin_modulus": 5.0}, "PhantomParams: unknown field(s) skin_modulus"),
    "wrong-schema": ({"schema_version": 7}, "PhantomParams.schema_version: got 7"),
    "out-of-range": ({"poisson_ratio": 0.5}, "PhantomParams.poisson_ratio: got 0.5; allowed range [0.0, 0.49]"),
    "not-an-object": ([1, 2], "expected a JSON object, got list"),
}


@pytest.mark.parametrize("content, message", FILES.values(), ids=FILES.keys())
def test_bad_params_file_exits_2(content, message, tmp_path, capsys):
    assert main(["simulate", "--params", write(tmp_path / "p.json", content)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_malformed_json_names_file_and_line(tmp_path, capsys):
    bad = tmp_path / "c.json"
    bad.write_text('{\n  "friction": 0.1,\n  "load_steps": ,\n}\n')
    assert main(["simulate", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: invalid JSON at line 3" in err


def test_missing_file_exits_2(tmp_path, capsys):
    missing = tmp_path / "nope.json"
    assert main(["simulate", "--params", str(missing)]) == 2
    assert f"--params: cannot read {missing}" in capsys.readouterr().err


def test_verbose_shows_the_traceback(capsys):
    assert main(["-v", "simulate", "--load-steps", "0"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.rstrip().endswith("ModelConfig.load_steps: got 0; allowed range [1, 1000]")


def test_help_exits_0(capsys):
    assert main(["simulate", "--help"]) == 0
    assert "--skin-modulus-mpa" in capsys.readouterr().out


def test_demo_refinement_is_validated_before_any_run(capsys):
    assert main(["fe-demo", "--mesh-refinement", "9"]) == 2
    assert "ModelConfig.mesh_refinement: got 9.0; allowed range [0.25, 4.0]" in capsys.readouterr().err


def _actions(parser, path=()):
    import argparse

    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _actions(sub, (*path, name))
        else:
            yield path, a


def test_every_flag_has_help_and_the_command_table_matches_the_stages():
    """Each option of each command says what it does, no metavar shows an internal dotted name, and the table
    the dispatcher reads (so that it imports one stage only) lists exactly the commands the stages register."""
    import argparse

    from planner.cli import ALL, STAGES, build_parser

    parser = build_parser(ALL)
    missing = [(" ".join(p), a.option_strings or a.dest) for p, a in _actions(parser) if not a.help and a.dest != "help"]
    assert not missing, missing
    leaky = [(" ".join(p), a.option_strings) for p, a in _actions(parser)
             if a.option_strings and a.metavar is None and "." in a.dest and a.nargs != 0 and not a.choices]
    assert not leaky, leaky
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert sorted(sub.choices) == sorted(STAGES)
    assert [a.dest for a in sub._choices_actions] == list(STAGES)  # --help lists them in the table's order
    assert {a.dest: a.help for a in sub._choices_actions} == {k: h for k, (_, h) in STAGES.items()}


@pytest.mark.parametrize("argv, banned", [
    (["--help"], ("torch", "mlflow", "pandas", "scipy", "matplotlib", "fastapi")),
    (["plan", "--json"], ("torch", "mlflow", "pandas", "scipy", "matplotlib", "fastapi")),
    (["predict", "--json"], ("torch", "mlflow", "pandas", "scipy", "matplotlib", "fastapi")),
], ids=["help", "plan", "predict"])
def test_fast_commands_import_nothing_heavy(argv, banned, tmp_path):
    """``--help`` and the surrogate's commands load neither PyTorch nor MLflow (seconds each) nor the FE stack."""
    import subprocess
    import sys

    code = ("import sys, contextlib, io\nfrom planner.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    rc = main({argv!r})\n"
            f"print(rc, sorted(m for m in {banned!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, check=True).stdout
    assert out.split(None, 1)[1].strip() == "[]", out
    assert list(tmp_path.iterdir()) == []  # nothing written where the user stands


def test_quiet_means_quiet_even_when_mlflow_builds_its_store(tmp_path):
    """``-q``: no progress bar, no log line, and none of MLflow's table-creation chatter on a fresh store."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}")
    env.pop("MLFLOW_LOGGING_LEVEL", None)
    proc = subprocess.run([sys.executable, "-m", "planner.cli", "-q", "campaign", "run", "--design", "sobol", "--n", "1",
                           "--name", "q", "--root", str(tmp_path), "--mesh-refinement", "0.3"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "" and (tmp_path / "mlflow.db").exists()
