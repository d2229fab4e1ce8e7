"""Benchmark of the planner: in-process ``plan()`` and the HTTP API under load, ratios in one run (issue 6).

    .venv/bin/python scripts/bench_api.py [--model champion] [--calls 2000] [--clients 50]
                                          [--seconds 10] [--rate 4] [--out runs/reports/bench_api.json]
    .venv/bin/python scripts/bench_api.py --mixed [--out runs/reports/bench_api_mixed.json]

1. In process (one BLAS thread, as the server): ``Planner.plan`` for the paper's cases, ``--calls`` calls each timed on its own (p50/p99 ms),
   against one ``Surrogate.predict`` call in the same process (the ratio is the cost of planning over one
   prediction); each case as given (friction and support drawn from their priors, 256 draws) and with
   every input known (``NAME_known``: the explicit plan). Goal: p99 <= 2 ms (set for explicit plans).
2. Over HTTP: ``targetmotion serve`` started as a subprocess on loopback, ``scripts/loadgen.py`` as a
   separate process, ``--clients`` concurrent keep-alive clients:
   - open loop, each client ``--rate`` plans per second (goal at 50 clients: p50 <= 5 ms, p99 <= 20 ms,
     0 errors), and the same load on ``/v1/predict`` (one surrogate call): the baseline for the ratio;
   - closed loop (each client sends as soon as answered): the server's capacity, where latency is queueing.
Prints a table and writes one JSON file. Times depend on the machine and its load; the ratios less so.

``--mixed`` (issue 26) instead: ``--clients`` keep-alive clients x 40 requests, a tenth of the bodies hostile
(NaN, infinities, lone surrogates, too few draws, broken JSON): counts transport errors, 500s and the hostile
bodies answered 422 (goals: 0, 0, all); then ``/v1/health`` polled while 8 clients send 4096-draw plans
back to back (goal: p99 under 20 ms), beside the same poll on an idle server.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import requests

from fem.io import atomic_write_text
from fem.params import PhantomParams
from planner.estimate import PhantomEstimate
from planner.planning import Planner

CASES = {
    "cube_full": PhantomParams(),
    "cube_partial": PhantomParams(support="partial"),
    "hemisphere": PhantomParams(geometry="hemisphere", target_depth_mm=20.0),
    "cube_partial_offset": PhantomParams(support="partial", offset_mm=2.5),
}
GOALS = {"plan_p99_ms": 2.0, "http_p50_ms": 5.0, "http_p99_ms": 20.0}


def _timed(fn, calls: int) -> np.ndarray:
    for _ in range(20):
        fn()
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return 1e3 * out


def in_process(model: str, calls: int) -> dict:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # as the server runs
    planner = Planner.load(model)
    out = {}
    base = _timed(lambda: planner.model.predict(PhantomParams(), 6.0), calls)
    out["predict"] = {"p50_ms": float(np.percentile(base, 50)), "p99_ms": float(np.percentile(base, 99))}
    for name, p in CASES.items():
        # As given (the friction and support sampled from their priors), and with every input known: the
        # explicit plan that issue 6's goal was set for (one row per entry, no draws).
        known = PhantomEstimate.from_params(p, friction=0.3, friction_sd=0.0, support_edge_sd_mm=0.0)
        for label, target in ((name, p), (f"{name}_known", known)):
            t = _timed(lambda target=target: planner.plan(target, 6.0), calls)
            out[label] = {"p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)),
                          "ratio_to_predict_p50": float(np.percentile(t, 50) / out["predict"]["p50_ms"])}
    return out


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_server(model: str) -> tuple[subprocess.Popen, str]:
    port = _port()
    url = f"http://127.0.0.1:{port}"
    server = subprocess.Popen([sys.executable, "-m", "planner.cli", "serve", "--model", model, "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for _ in range(300):
        try:
            if requests.get(f"{url}/v1/health", timeout=1).ok:
                return server, url
        except requests.ConnectionError:
            if server.poll() is not None:
                raise SystemExit(f"server failed to start: {server.stderr.read()}")
            time.sleep(0.2)
    server.kill()
    raise SystemExit("server did not start within 60 s")


HOSTILE_BODIES = (
    b'{"indentation_mm": NaN}', b'{"indentation_mm": Infinity}', b'{"indentation_mm": 1e400}',
    b'{"params": {"skin_modulus_mpa": NaN}}', b'{"estimate": {"skin_modulus_ratio_sd": -Infinity}}',
    b'{"tolerance_mm": NaN}', b'{"params": {"geometry": "\\ud800"}}', b'{"\\udfff": 1}',
    b'{"estimate": {"skin_modulus_ratio_sd": 5}, "samples": 1}', b'{"params": {"support": ',
)
VALID_BODY = b'{"params": {"support": "partial", "offset_mm": 1.0}}'
BIG_PLAN = json.dumps({"estimate": {"support": "partial", "skin_modulus_ratio_sd": 5.0, "target_depth_sd_mm": 0.5},
                       "samples": 4096}).encode()


def _client(host: str, port: int, n: int, seed: int, hostile_share: float) -> dict:
    """One keep-alive client: ``n`` POSTs to /v1/plan, a ``hostile_share`` of them hostile; it reconnects only
    after a transport error, which it counts."""
    import http.client

    rng = np.random.default_rng(seed)
    out = {"transport_errors": 0, "status": {}, "hostile": 0, "hostile_422": 0, "valid": 0, "valid_200": 0}
    conn = http.client.HTTPConnection(host, port, timeout=30)
    for _ in range(n):
        hostile = rng.random() < hostile_share
        body = HOSTILE_BODIES[rng.integers(len(HOSTILE_BODIES))] if hostile else VALID_BODY
        try:
            conn.request("POST", "/v1/plan", body=body, headers={"Content-Type": "application/json"})
            r = conn.getresponse()
            r.read()
        except (OSError, http.client.HTTPException):
            out["transport_errors"] += 1
            conn.close()
            conn = http.client.HTTPConnection(host, port, timeout=30)
            continue
        out["status"][r.status] = out["status"].get(r.status, 0) + 1
        key = "hostile" if hostile else "valid"
        out[key] += 1
        out[f"{key}_{422 if hostile else 200}"] += int(r.status == (422 if hostile else 200))
    conn.close()
    return out


def _health_latencies(host: str, port: int, polls: int, interval_s: float) -> np.ndarray:
    import http.client

    conn = http.client.HTTPConnection(host, port, timeout=30)
    out = []
    for _ in range(polls):
        t = time.perf_counter()
        conn.request("GET", "/v1/health")
        conn.getresponse().read()
        out.append(time.perf_counter() - t)
        time.sleep(interval_s)
    conn.close()
    return 1e3 * np.asarray(out)


def mixed(model: str, clients: int, requests_each: int = 40, hostile_share: float = 0.1) -> dict:
    """Hostile bodies mixed into a load, and health behind large plans (see the module docstring)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor
    from urllib.parse import urlparse

    server, url = _start_server(model)
    host, port = urlparse(url).hostname, urlparse(url).port
    try:
        with ThreadPoolExecutor(clients) as pool:
            parts = list(pool.map(lambda i: _client(host, port, requests_each, i, hostile_share), range(clients)))
        total = {k: sum(p[k] for p in parts) for k in ("transport_errors", "hostile", "hostile_422", "valid", "valid_200")}
        statuses: dict[int, int] = {}
        for p in parts:
            for k, v in p["status"].items():
                statuses[k] = statuses.get(k, 0) + v
        idle = _health_latencies(host, port, 200, 0.02)
        stop = threading.Event()
        big = {"plans": 0, "errors": 0}

        def planner_client() -> None:
            import http.client

            conn = http.client.HTTPConnection(host, port, timeout=120)
            while not stop.is_set():
                try:
                    conn.request("POST", "/v1/plan", body=BIG_PLAN, headers={"Content-Type": "application/json"})
                    r = conn.getresponse()
                    r.read()
                    big["plans"] += int(r.status == 200)
                except (OSError, http.client.HTTPException):
                    big["errors"] += 1
                    conn = http.client.HTTPConnection(host, port, timeout=120)
            conn.close()

        threads = [threading.Thread(target=planner_client) for _ in range(8)]
        for t in threads:
            t.start()
        time.sleep(1.0)  # the large plans are under way
        busy = _health_latencies(host, port, 200, 0.02)
        stop.set()
        for t in threads:
            t.join()
    finally:
        server.terminate()
        server.wait(timeout=20)
    return {"clients": clients, "requests_each": requests_each, "hostile_share": hostile_share, **total,
            "status_counts": {str(k): v for k, v in sorted(statuses.items())},
            "health_idle_p50_ms": float(np.percentile(idle, 50)), "health_idle_p99_ms": float(np.percentile(idle, 99)),
            "health_busy_p50_ms": float(np.percentile(busy, 50)), "health_busy_p99_ms": float(np.percentile(busy, 99)),
            "large_plans": big["plans"], "large_plan_errors": big["errors"]}


def over_http(model: str, clients: int, seconds: float, rate: float) -> dict:
    server, url = _start_server(model)
    try:

        def load(path: str, r: float, body: str | None = None) -> dict:
            cmd = [sys.executable, str(Path(__file__).with_name("loadgen.py")), url, "--clients", str(clients),
                   "--seconds", str(seconds), "--rate", str(r), "--path", path]
            if body:
                cmd += ["--body", body]
            return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)

        predict_body = '{"params": {"support": "partial", "offset_mm": 1.0}, "indentation_mm": 6}'
        return {"open_plan": load("/v1/plan", rate), "open_predict": load("/v1/predict", rate, predict_body),
                "closed_plan": load("/v1/plan", 0.0)}
    finally:
        server.terminate()
        server.wait(timeout=20)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="champion", help="'champion' (shipped) or a model directory")
    ap.add_argument("--calls", type=int, default=2000, help="in-process calls per case")
    ap.add_argument("--clients", type=int, default=50, help="concurrent HTTP clients")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each open/closed-loop load")
    ap.add_argument("--rate", type=float, default=4.0, help="plans a second per client in the open loop")
    ap.add_argument("--mixed", action="store_true", help="hostile bodies in a load, and health behind large plans")
    ap.add_argument("--out", default=None, help="JSON report (default runs/reports/bench_api.json, or bench_api_mixed.json)")
    args = ap.parse_args()
    if args.mixed:
        r = mixed(args.model, args.clients)
        print(f"{r['clients']} clients x {r['requests_each']} requests, {100 * r['hostile_share']:.0f} % hostile: "
              f"{r['transport_errors']} transport errors, {r['status_counts'].get('500', 0)} answers of 500, "
              f"hostile answered 422: {r['hostile_422']} of {r['hostile']}, valid answered 200: {r['valid_200']} of {r['valid']} "
              f"(status counts {r['status_counts']})")
        ok = r["transport_errors"] == 0 and r["status_counts"].get("500", 0) == 0 and r["hostile_422"] == r["hostile"]
        print(f"  goal (0 transport errors, 0 answers of 500, every hostile body a 422): {'met' if ok else 'MISSED'}")
        print(f"/v1/health idle: p50 {r['health_idle_p50_ms']:.2f} ms, p99 {r['health_idle_p99_ms']:.2f} ms; while 8 clients "
              f"send 4096-draw plans ({r['large_plans']} answered, {r['large_plan_errors']} errors): p50 "
              f"{r['health_busy_p50_ms']:.2f} ms, p99 {r['health_busy_p99_ms']:.2f} ms "
              f"({r['health_busy_p99_ms'] / r['health_idle_p99_ms']:.1f}x idle); goal p99 < 20 ms: "
              f"{'met' if r['health_busy_p99_ms'] < 20 else 'MISSED'}")
        atomic_write_text(args.out or str(Path("runs") / "reports" / "bench_api_mixed.json"), json.dumps(r, indent=1))
        return 0
    args.out = args.out or str(Path("runs") / "reports" / "bench_api.json")
    local = in_process(args.model, args.calls)
    http = over_http(args.model, args.clients, args.seconds, args.rate)
    print(f"in process ({args.calls} calls each): one Surrogate.predict p50 {local['predict']['p50_ms']:.3f} ms, "
          f"p99 {local['predict']['p99_ms']:.3f} ms")
    for name in (n + k for n in CASES for k in ("", "_known")):
        r = local[name]
        print(f"  plan {name:28s} p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  ({r['ratio_to_predict_p50']:.1f}x one predict)"
              f"  goal p99 <= {GOALS['plan_p99_ms']:g} ms: {'met' if r['p99_ms'] <= GOALS['plan_p99_ms'] else 'MISSED'}")
    for key, label in (("open_plan", "POST /v1/plan, open loop"), ("open_predict", "POST /v1/predict, open loop"),
                       ("closed_plan", "POST /v1/plan, closed loop (capacity)")):
        r = http[key]
        print(f"{label:40s} {r['clients']} clients x {r['rate_per_client']:g}/s: {r['requests']} requests, {r['errors']} errors, "
              f"{r['throughput_rps']:.0f} req/s, p50 {r['p50_ms']:.2f} ms, p99 {r['p99_ms']:.2f} ms")
    o = http["open_plan"]
    met = o["p50_ms"] <= GOALS["http_p50_ms"] and o["p99_ms"] <= GOALS["http_p99_ms"] and o["errors"] == 0
    print(f"goal (50 clients, p50 <= 5 ms, p99 <= 20 ms, 0 errors) at {o['throughput_rps']:.0f} req/s: {'met' if met else 'MISSED'}; "
          f"plan/predict latency ratio over HTTP {o['p50_ms'] / http['open_predict']['p50_ms']:.2f}")
    doc = {"in_process": local, "http": http, "goals": GOALS, "model": args.model}
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    print(json.dumps({"plan_p99_ms": max(local[n]["p99_ms"] for n in CASES), "http_p50_ms": o["p50_ms"], "http_p99_ms": o["p99_ms"],
                      "errors": o["errors"], "throughput_rps": o["throughput_rps"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
