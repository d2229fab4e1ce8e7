"""The HTTP API on a real uvicorn server over loopback: answers, errors, and a schema-driven fuzz."""

import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

OPENAPI = Path(__file__).resolve().parents[1] / "planner" / "openapi.json"
schema = schemathesis.openapi.from_path(str(OPENAPI))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(model_dir, port):
    return subprocess.Popen([sys.executable, "-m", "planner.cli", "serve", "--model", str(model_dir), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def server(planning_model_dir):
    port = _free_port()
    proc = _serve(planning_model_dir, port)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            if requests.get(f"{url}/v1/health", timeout=1).ok:
                break
        except requests.ConnectionError:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {proc.stderr.read()}")
            time.sleep(0.3)
    else:
        proc.kill()
        raise RuntimeError("server did not start within 90 s")
    yield url
    proc.terminate()
    proc.wait(timeout=20)


def test_committed_schema_is_the_served_one(server):
    served = requests.get(f"{server}/openapi.json", timeout=5).json()
    assert json.loads(OPENAPI.read_text()) == served, "regenerate with: targetmotion serve --openapi planner/openapi.json"


def test_plan_predict_model_and_health(server):
    known = {"friction": 0.1, "friction_sd": 0.0, "support_edge_sd_mm": 0.0}
    r = requests.post(f"{server}/v1/plan", json={"params": {"support": "partial", "offset_mm": 1.0}, "indentation_mm": 5, **known},
                      timeout=5)
    assert r.status_code == 200
    plan = r.json()
    assert plan["status"] == "ok" and plan["params"]["support"] == "partial" and plan["params"]["skin_modulus_mpa"] == 0.5
    assert plan["entry_shift_mm"] > 0.3 and plan["residual_miss_mm"] < plan["naive_miss_mm"]  # shifted from above the target
    r = requests.post(f"{server}/v1/plan", json={"estimate": {"support": "partial", "skin_modulus_ratio_sd": 5.0, **known},
                                                 "samples": 64}, timeout=5)
    assert r.status_code == 200 and r.json()["input_samples"] == 64
    p = requests.post(f"{server}/v1/predict", json={"params": {}, "indentation_mm": 3}, timeout=5).json()
    assert p["motion_lo_mm"] < p["motion_mm"] < p["motion_hi_mm"] and not p["extrapolating"]
    info = requests.get(f"{server}/v1/model", timeout=5).json()
    assert info["campaigns"] == ["syn_full", "syn_partial"] and info["data_hash"]
    assert 0 < info["test_metrics"]["overall"]["p95_rel_error"] < 1
    assert requests.get(f"{server}/v1/health", timeout=5).json()["status"] == "ok"


def test_plan_with_priors_and_a_test_push(server):
    body = {"params": {"support": "partial", "offset_mm": 2.0}, "tolerance_mm": 50}
    r = requests.post(f"{server}/v1/plan", json=body, timeout=5)
    assert r.status_code == 200
    assert {d["name"]: d["source"] for d in r.json()["inputs"]} == {"friction": "prior", "support_edge": "prior"}
    rows = [{"indentation_mm": d, "force_n": 0.25 * d, "target_u_mm": 0.2 * d, "target_v_mm": 0.4 * d} for d in (0.5, 1.0, 1.5, 2.0)]
    r = requests.post(f"{server}/v1/plan", json={**body, "measurements": rows, "force_sigma_n": 0.01, "sigma_mm": 0.01}, timeout=30)
    assert r.status_code == 200, r.text
    assert r.headers.get("x-plan-runner") == "process"  # importance sampling runs beside the server, not in it
    nw = r.json()["narrowing"]
    assert nw["observations"] == 12 and nw["measured"] == ["force_n", "target_u_mm", "target_v_mm"]
    r = requests.post(f"{server}/v1/plan", json={**body, "measurements": [rows[0], {"indentation_mm": 1.0, "force_n": 0.2}],
                                                 "force_sigma_n": 0.01, "sigma_mm": 0.01}, timeout=5)
    assert r.status_code == 422 and "target_u_mm is given in some readings and not in others" in r.text
    r = requests.post(f"{server}/v1/plan", json={**body, "measurements": rows[:1]}, timeout=5)
    assert r.status_code == 422 and "force_n is given without its uncertainty" in r.text
    r = requests.post(f"{server}/v1/plan", json={"estimate": {"support": "partial"}, "friction": 0.2}, timeout=5)
    assert r.status_code == 422 and "go inside the estimate" in r.text


@pytest.mark.parametrize("body, field, fragment", [
    ({"params": {"skin_modulus_mpa": "soft"}}, "skin_modulus_mpa", "valid number"),
    ({"params": {"skin_modulus_mpa": 500}}, "skin_modulus_mpa", "less than or equal to 50"),
    ({"params": {"colour": "red"}}, "colour", "Extra inputs"),
    ({"params": {"target_depth_mm": 3}}, "target_depth_mm", "must clear"),
    ({"indentation_mm": -1}, "indentation_mm", "greater than 0"),
    ({"params": {}, "estimate": {}}, None, "either params or estimate"),
    ({"measurements": []}, "measurements", "at least 1 item"),
    ({"measurements": [{"indentation_mm": "deep"}]}, "indentation_mm", "valid number"),
    ({"measurements": [{"indentation_mm": 1.0, "colour": 2}]}, "colour", "Extra inputs"),
    ({"measurements": [{"indentation_mm": 1.0}] * 201}, "measurements", "at most 200 items"),
    ({"friction": 2.0}, "friction", "less than or equal to 1.2"),
])
def test_bad_bodies_get_field_level_422(server, body, field, fragment):
    r = requests.post(f"{server}/v1/plan", json=body, timeout=5)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert any(fragment in d["msg"] and (field is None or d["loc"][-1] == field) for d in detail), detail


def test_malformed_and_huge_bodies_are_clear_4xx(server):
    r = requests.post(f"{server}/v1/plan", data=b"{not json", headers={"content-type": "application/json"}, timeout=5)
    assert r.status_code == 422 and r.json()["detail"][0]["type"] == "json_invalid"
    r = requests.post(f"{server}/v1/plan", data=b" " * 200_000, headers={"content-type": "application/json"}, timeout=5)
    assert r.status_code == 413 and "over" in r.json()["detail"]

    def chunks():  # no Content-Length: the limit must hold on the bytes actually received
        for _ in range(100):
            yield b" " * 4096

    r = requests.post(f"{server}/v1/plan", data=chunks(), headers={"content-type": "application/json"}, timeout=5)
    assert r.status_code == 413
    assert requests.get(f"{server}/v1/nothing", timeout=5).status_code == 404


@schema.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_fuzzed_from_the_openapi_schema_without_server_errors(case, server):
    # Every default check but one: a schema-valid phantom may still fail the records' fit checks (a target
    # that pokes through the skin), which JSON Schema cannot express; those get a field-level 422.
    response = case.call_and_validate(base_url=server, excluded_checks=[positive_data_acceptance])
    if response.status_code == 422 and case.method == "POST":
        assert all(d["msg"] for d in response.json()["detail"])


def test_a_corrupt_model_stops_startup_with_a_clear_message(tmp_path, planning_model_dir):
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in Path(planning_model_dir).iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "weights.npz").write_bytes(b"garbage")
    proc = _serve(bad, _free_port())
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 2 and "weights.npz: not a weights archive" in err, err
    proc = _serve(tmp_path / "missing", _free_port())
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 2 and re.search(r"--model \S+missing: no such model directory; allowed: .champion.", err), err


def test_the_rate_limiter_forgets_clients_whose_bucket_has_filled_again(monkeypatch):
    """A bucket full again is a new client's: it is dropped, so a server that meets many addresses does not grow."""
    import asyncio

    import planner.api as api

    clock = [1000.0]
    monkeypatch.setattr(api.time, "monotonic", lambda: clock[0])
    sent = []

    async def app(scope, receive, send):  # noqa: ANN001, ANN202
        sent.append(scope["client"][0])

    async def send(message):  # noqa: ANN001, ANN202
        if "status" in message:
            sent.append(message["status"])

    limiter = api.RateLimit(app, per_second=2.0, burst=3)
    for i in range(500):
        asyncio.run(limiter({"type": "http", "client": (f"10.0.{i // 256}.{i % 256}", 1)}, None, send))
    assert len(limiter._buckets) == 500
    for _ in range(4):  # one client over its burst: the fourth request is refused
        asyncio.run(limiter({"type": "http", "client": ("10.9.9.9", 1)}, None, send))
    assert sent[-1] == 429
    clock[0] += 0.9  # not yet a second: nothing pruned, the busy client still limited
    asyncio.run(limiter({"type": "http", "client": ("10.9.9.9", 1)}, None, send))
    assert len(limiter._buckets) == 501
    clock[0] += 1.0  # every bucket has refilled (3 tokens at 2 a second): all dropped but the one just used
    asyncio.run(limiter({"type": "http", "client": ("10.9.9.9", 1)}, None, send))
    assert list(limiter._buckets) == ["10.9.9.9"]
