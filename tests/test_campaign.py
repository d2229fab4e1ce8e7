"""Campaigns: resumable, nothing recorded twice, failures recorded, the same results on every executor."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fem.params import ModelConfig, PhantomParams
from sampling.campaign import run_points, status
from sampling.executors import InProcessExecutor, make_executor
from sampling.store import ResultStore, failure_rows, run_key

FAST = ModelConfig(mesh_refinement=0.5, load_steps=3)


def _points(n, seed=0):
    rng = np.random.default_rng(seed)
    return [
        (PhantomParams(skin_modulus_mpa=float(s), target_depth_mm=float(d)), FAST)
        for s, d in zip(rng.uniform(0.1, 2.0, n), rng.uniform(15, 25, n))
    ]


def test_key_depends_on_every_input():
    p, c = PhantomParams(), ModelConfig()
    k = run_key(p, c)
    assert k == run_key(PhantomParams(), ModelConfig())
    assert k != run_key(p.replaced(skin_modulus_mpa=0.6), c)
    assert k != run_key(p, c.replaced(friction=0.2))
    assert k != run_key(p, c, model_version="other")


def test_store_is_atomic_and_deduplicates(tmp_path):
    store = ResultStore(tmp_path / "c")
    p, c = PhantomParams(), ModelConfig()
    rows = failure_rows("k1", 0, p, c, "MeshGenerationError: test", 0.1)
    store.record(rows)
    store.compact()
    store.record(rows)  # as if killed between compaction and the part's removal
    t = store.table()
    assert len(t) == 1 and t.loc[0, "failure_reason"] == "MeshGenerationError: test"
    assert not list((tmp_path / "c").rglob("*.tmp"))


def test_failures_are_recorded_and_the_campaign_goes_on(tmp_path, monkeypatch):
    import fem.model

    real = fem.model.simulate

    def flaky(params, config=None):
        if params.skin_modulus_mpa > 1.0:
            from fem.errors import SolverError

            raise SolverError("contact Newton did not converge (test)")
        return real(params, config)

    monkeypatch.setattr(fem.model, "simulate", flaky)
    store = ResultStore(tmp_path / "flaky")
    pts = _points(4, seed=3)
    summary = run_points(store, pts, {"design": "test"}, InProcessExecutor())
    s = status(store)
    n_bad = sum(p.skin_modulus_mpa > 1.0 for p, _ in pts)
    assert 0 < n_bad < 4
    assert summary.failed == s["failed"] == n_bad and s["done"] == 4 - n_bad and s["pending"] == 0
    assert all("did not converge" in f["reason"] for f in s["failures"])


def test_rerun_skips_what_is_done(tmp_path):
    store = ResultStore(tmp_path / "c")
    pts = _points(3)
    first = run_points(store, pts[:2], {"design": "t"}, InProcessExecutor())
    assert first.ran == 2
    # Same campaign, same points: nothing to do.
    again = run_points(store, pts[:2], {"design": "t"}, InProcessExecutor())
    assert again.ran == 0 and again.already_done == 2
    t = store.table()
    assert t.groupby("key").size().eq(3).all()  # 3 load steps each, once


def test_a_different_design_under_the_same_name_is_refused(tmp_path):
    store = ResultStore(tmp_path / "c")
    store.ensure_manifest({"design": "sobol", "n": 4, "seed": 0})
    with pytest.raises(ValueError, match="different design"):
        store.ensure_manifest({"design": "lhs", "n": 4, "seed": 0})


def _table_by_key(store):
    t = store.table()
    cols = ["key", "step", "target_motion_mm", "force_n", "target_u_mm", "target_v_mm"]
    return t[cols].sort_values(["key", "step"]).reset_index(drop=True)


@pytest.mark.slow
def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_result(tmp_path):
    """Kill the campaign CLI with SIGKILL three times mid-run, resume, compare with a clean run."""
    rng = np.random.default_rng(11)
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'mlflow.db'}")
    cmd = [sys.executable, "-m", "planner.cli", "campaign", "run", "--design", "sobol", "--n", "8", "--seed", "5",
           "--name", "killed", "--root", str(tmp_path), "--mesh-refinement", "0.5", "--json"]
    for _ in range(3):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(6.0, 14.0)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    clean = [c if c != "killed" else "clean" for c in cmd]
    subprocess.run(clean, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed, ref = ResultStore(tmp_path / "killed"), ResultStore(tmp_path / "clean")
    s = status(killed)
    assert s["pending"] == 0 and s["done"] + s["failed"] == 8
    runs = killed.runs()
    assert runs["key"].is_unique and len(runs) == 8
    pd.testing.assert_frame_equal(_table_by_key(killed), _table_by_key(ref), check_exact=False, rtol=1e-9)


def test_dask_local_cluster_gives_the_in_process_results(tmp_path):
    pts = _points(2, seed=7)
    a, b = ResultStore(tmp_path / "a"), ResultStore(tmp_path / "b")
    run_points(a, pts, {"design": "t"}, InProcessExecutor())
    ex = make_executor("dask", workers=2)
    try:
        run_points(b, pts, {"design": "t"}, ex)
    finally:
        ex.close()
    pd.testing.assert_frame_equal(_table_by_key(a), _table_by_key(b), check_exact=False, rtol=1e-9)


def test_unreachable_scheduler_is_a_clear_error():
    with pytest.raises(ConnectionError, match="scheduler 'tcp://127.0.0.1:1': unreachable"):
        make_executor(scheduler="tcp://127.0.0.1:1")


def test_status_of_unknown_campaign(tmp_path):
    with pytest.raises(ValueError, match="no such campaign"):
        status(ResultStore(tmp_path / "nope"))


def test_campaign_cli_is_an_mlflow_run_read_back_through_the_client(tmp_path, monkeypatch, capsys):
    import mlflow
    from mlflow.tracking import MlflowClient

    from planner.cli import main

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    args = ["campaign", "run", "--design", "lhs", "--n", "2", "--seed", "4", "--name", "tracked",
            "--root", str(tmp_path / "c"), "--mesh-refinement", "0.5", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ran"] == 2 and out["failed"] == 0
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("campaigns")
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.run_name == "tracked" and run.info.status == "FINISHED"
    assert run.data.params["design"] == "lhs" and run.data.params["n"] == "2" and run.data.params["seed"] == "4"
    assert json.loads(run.data.params["model_config"])["mesh_refinement"] == 0.5
    assert run.data.metrics["runs_done"] == 2 and run.data.metrics["failures"] == 0
    assert run.data.metrics["mean_wall_s"] > 0
    artifacts = [a.path for a in client.list_artifacts(run.info.run_id)]
    assert "results.parquet" in artifacts
    mlflow.set_tracking_uri(None)


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_existing_dask_cluster_of_separate_processes_gives_the_in_process_results(tmp_path):
    """A scheduler and two workers started as their own processes on loopback, reached by address."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    bindir = Path(sys.executable).parent
    env = dict(os.environ, MKL_NUM_THREADS="1", OMP_NUM_THREADS="1")
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        deadline = time.time() + 60
        while True:
            try:
                with Client(address, timeout=5) as c:
                    if len(c.scheduler_info()["workers"]) == 2:
                        break
            except OSError:
                pass
            if time.time() > deadline:
                pytest.fail("the Dask cluster did not come up within 60 s")
            time.sleep(1)
        pts = _points(2, seed=9)
        a, b = ResultStore(tmp_path / "a"), ResultStore(tmp_path / "b")
        run_points(a, pts, {"design": "t"}, InProcessExecutor())
        ex = make_executor(scheduler=address)
        try:
            assert ex.workers == 2
            run_points(b, pts, {"design": "t"}, ex)
        finally:
            ex.close()
        pd.testing.assert_frame_equal(_table_by_key(a), _table_by_key(b), check_exact=False, rtol=1e-9)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_process_killed_while_mlflow_builds_its_sqlite_store_leaves_no_half_store(tmp_path):
    """MLflow builds a new SQLite store's schema in seconds of migrations; killed in between, an in-place build
    left a database every later call refused. The store is built aside and linked in whole."""
    db = tmp_path / "runs" / "mlflow.db"
    env = dict(os.environ, MLFLOW_TRACKING_URI=f"sqlite:///{db}")
    code = "from sampling.tracking import experiment; experiment('campaigns')"
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (db.parent.exists() and any(db.parent.iterdir())) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # into the migrations
    building = proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert building, "the first call finished before it could be killed: the test proves nothing"
    assert not db.exists()  # nothing half-built in place
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-2000:]
    from mlflow.tracking import MlflowClient

    assert MlflowClient(tracking_uri=env["MLFLOW_TRACKING_URI"]).get_experiment_by_name("campaigns") is not None
    inode = db.stat().st_ino
    from sampling.tracking import ensure_sqlite_store

    ensure_sqlite_store(db)  # an existing store is left as it is
    assert db.stat().st_ino == inode


def test_stored_runs_keep_their_keys_and_old_campaigns_resume(tmp_path):
    """A field added to PhantomParams (entry_mm) must not change the keys of runs stored before it, nor make a
    stored campaign's manifest differ from the same campaign asked for again."""
    import json as _json
    import shutil
    from pathlib import Path as _Path

    from fem.params import ModelConfig as _MC, PhantomParams as _PP
    from sampling.store import PARAM_FIELDS

    committed = _Path(__file__).resolve().parents[1] / "runs" / "campaigns" / "test_cube_full"
    stored = ResultStore(committed)
    runs = stored.table().drop_duplicates("key")
    for _, row in runs.head(20).iterrows():
        p = _PP.from_dict({f: row[f] for f in PARAM_FIELDS if f in row and f != "entry_mm"})
        assert run_key(p, _MC.from_dict(_json.loads(row["config_json"])), row["model_version"]) == row["key"]
    copy = tmp_path / "old"
    shutil.copytree(committed, copy, ignore=shutil.ignore_patterns(".writer.lock*"))
    old = ResultStore(copy).manifest()
    assert "entry_mm" not in old["space"]["base"]
    again = _json.loads(_json.dumps(old))
    again["space"]["base"]["entry_mm"] = 0.0  # the same campaign's manifest as the current code writes it
    ResultStore(copy).ensure_manifest(again)  # no "different space"
    again["space"]["base"]["entry_mm"] = 1.0
    with pytest.raises(ValueError, match="different space"):
        ResultStore(copy).ensure_manifest(again)
