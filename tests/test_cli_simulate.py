"""`targetmotion simulate` end to end, on a coarse mesh."""

import json

import pytest

import fem.mesh
import fem.model
import fem.ramp
from planner.cli import main

COARSE = ["--mesh-refinement", "0.7071", "--load-steps", "3"]


def test_simulate_json_has_the_promised_fields(capsys):
    assert main(["simulate", *COARSE, "--indentation-mm", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("target_motion_mm", "target_displacement_mm", "force_n", "steps", "dofs", "wall_s"):
        assert key in out
    assert len(out["target_displacement_mm"]) == 3
    assert len(out["steps"]) == 3
    assert out["steps"][-1]["indentation_mm"] == pytest.approx(4.0)
    assert out["target_motion_mm"] == out["steps"][-1]["target_motion_mm"] > 0


def test_flags_override_files_and_reach_the_model(tmp_path, capsys):
    (tmp_path / "p.json").write_text(json.dumps({"geometry": "cube", "skin_modulus_mpa": 0.5}))
    assert main(["simulate", "--params", str(tmp_path / "p.json"), "--skin-modulus-mpa", "5", *COARSE, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["params"]["skin_modulus_mpa"] == 5.0


def test_table_and_section_figure(tmp_path, capsys):
    fig = tmp_path / "section.png"
    assert main(["simulate", *COARSE, "--figure", str(fig)]) == 0
    out = capsys.readouterr().out
    assert "target motion mm" in out and "DOFs" in out
    assert fig.stat().st_size > 10_000


def test_the_field_for_paraview_is_the_runs(tmp_path, capsys):
    """``simulate --vtk``: meshio (and VTK, where installed) reads back the run's mesh, displacement and regions."""
    import meshio
    import numpy as np

    from fem.export import element_gradients, linear_stress
    from fem.params import ModelConfig, PhantomParams

    out = tmp_path / "field.vtu"
    assert main(["simulate", *COARSE, "--offset-mm", "2", "--vtk", str(out)]) == 0
    capsys.readouterr()
    sol = fem.model.solve(PhantomParams(offset_mm=2.0), ModelConfig(mesh_refinement=0.7071, load_steps=3))
    n = sol.mesh.mesh.p.shape[1]
    vtu = meshio.read(out)
    assert vtu.points.shape == (n, 3) and np.allclose(vtu.points, sol.mesh.mesh.p.T)
    assert np.allclose(vtu.point_data["displacement_mm"], sol.displacement[:, :n].T, rtol=1e-12, atol=1e-12)
    assert set(np.unique(vtu.cell_data["material"][0])) == {0, 1, 2}  # skin, gel, target
    # The stress: the law applied to each element's gradient; under the indentor the skin is in compression.
    stress = linear_stress(element_gradients(sol.basis, sol.displacement), sol.mesh.material.astype(int),
                           np.array([0.5, 0.01, 0.5]), 0.3)
    assert np.allclose(vtu.cell_data["stress_mpa"][0][:, 2], stress[:, 2, 2])
    centroids = sol.mesh.mesh.p[:, sol.mesh.mesh.t].mean(axis=1)
    under = (np.hypot(centroids[0], centroids[1]) < 1.0) & (centroids[2] > 40.0)
    assert np.median(vtu.cell_data["stress_mpa"][0][under, 2]) < 0
    assert "linear elastic" in out.read_text()[:600]
    # The pieces on closed forms: a linear field's gradient is its matrix in every element; uniaxial strain's stress.
    A = np.array([[0.01, 0.002, 0.0], [0.0, -0.003, 0.001], [0.004, 0.0, 0.02]])
    linear = A @ sol.basis.doflocs
    assert np.allclose(element_gradients(sol.basis, linear), A, atol=1e-12)
    lam, mu = 0.5 * 0.3 / (1.3 * 0.4), 0.5 / 2.6
    uni = linear_stress(np.diag([0.01, 0.0, 0.0])[None], np.array([0]), np.array([0.5]), 0.3)[0]
    assert uni == pytest.approx(np.diag([(lam + 2 * mu) * 0.01, lam * 0.01, lam * 0.01]))
    try:
        import vtk  # noqa: F401 - optional: ParaView's own reader
    except ImportError:
        pass
    else:
        from vtk import vtkXMLUnstructuredGridReader

        reader = vtkXMLUnstructuredGridReader()
        reader.SetFileName(str(out))
        reader.Update()
        assert reader.GetOutput().GetNumberOfPoints() == n
    assert main(["simulate", "--vtk", str(tmp_path)]) == 2
    assert "give the path of a .vtu file" in capsys.readouterr().err


def test_table_shows_the_rupture_and_the_penetration(capsys):
    """``--effect rupture:strain_threshold=...``: the rupture's point in the footer, the cut depth as a column."""
    assert main(["simulate", *COARSE, "--effect", "rupture:strain_threshold=0.05"]) == 0
    out = capsys.readouterr().out
    assert "penetration mm" in out
    footer = next(line for line in out.splitlines() if line.startswith("effect outputs:"))
    values = dict(item.rsplit(" ", 1) for item in footer.removeprefix("effect outputs: ").split(", "))
    assert float(values["rupture_skin_strain"]) == pytest.approx(0.05, rel=1e-5)
    assert 0 < float(values["rupture_indentation_mm"]) < 6 and float(values["rupture_force_n"]) > 0


@pytest.mark.parametrize(
    "flags, field",
    [
        (["--skin-modulus-mpa", "500"], "skin_modulus_mpa"),
        (["--target-depth-mm", "3"], "target_depth_mm"),
        (["--offset-mm", "15.9"], "offset_mm"),
        (["--geometry", "hemisphere", "--offset-mm", "-17"], "offset_mm"),
    ],
    ids=["modulus-out-of-range", "target-too-shallow", "offset-outside-cube", "offset-below-base"],
)
def test_bad_input_is_refused_before_meshing(flags, field, capsys, monkeypatch):
    def no_meshing(*args, **kwargs):
        raise AssertionError("meshing started before the input was checked")

    monkeypatch.setattr(fem.ramp, "mesh_phantom", no_meshing)
    monkeypatch.setattr(fem.mesh, "mesh_phantom", no_meshing)
    assert main(["simulate", *flags, "--json"]) == 2
    err = capsys.readouterr().err
    assert field in err and "got" in err
