"""Benchmark of the planner: in-process ``plan()`` and the HTTP API under load, ratios in one run (issue 6).

    .venv/bin/python scripts/bench_api.py [--model runs/models/champion] [--calls 2000] [--clients 50]
                                          [--seconds 10] [--rate 4] [--out runs/reports/bench_api.json]

1. In process (one torch thread, as the server): ``Planner.plan`` for the paper's cases, ``--calls`` calls each timed on its own (p50/p99 ms),
   against one ``Surrogate.predict`` call in the same process (the ratio is the cost of planning over one
   prediction). Goal: p99 <= 2 ms.
2. Over HTTP: ``targetmotion serve`` started as a subprocess on loopback, ``scripts/loadgen.py`` as a
   separate process, ``--clients`` concurrent keep-alive clients:
   - open loop, each client ``--rate`` plans per second (goal at 50 clients: p50 <= 5 ms, p99 <= 20 ms,
     0 errors), and the same load on ``/v1/predict`` (one surrogate call): the baseline for the ratio;
   - closed loop (each client sends as soon as answered): the server's capacity, where latency is queueing.
Prints a table and writes one JSON file. Times depend on the machine and its load; the ratios less so.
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
from planner.plan import Planner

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
    import torch

    torch.set_num_threads(1)  # as the server runs
    planner = Planner.load(model)
    out = {}
    base = _timed(lambda: planner.model.predict(PhantomParams(), 6.0), calls)
    out["predict"] = {"p50_ms": float(np.percentile(base, 50)), "p99_ms": float(np.percentile(base, 99))}
    for name, p in CASES.items():
        t = _timed(lambda p=p: planner.plan(p, 6.0), calls)
        out[name] = {"p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)),
                     "ratio_to_predict_p50": float(np.percentile(t, 50) / out["predict"]["p50_ms"])}
    return out


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def over_http(model: str, clients: int, seconds: float, rate: float) -> dict:
    port = _port()
    url = f"http://127.0.0.1:{port}"
    server = subprocess.Popen([sys.executable, "-m", "planner.cli", "serve", "--model", model, "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(300):
            try:
                if requests.get(f"{url}/v1/health", timeout=1).ok:
                    break
            except requests.ConnectionError:
                if server.poll() is not None:
                    raise SystemExit(f"server failed to start: {server.stderr.read()}")
                time.sleep(0.2)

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
    ap.add_argument("--model", default=str(Path("runs") / "models" / "champion"))
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=4.0)
    ap.add_argument("--out", default=str(Path("runs") / "reports" / "bench_api.json"))
    args = ap.parse_args()
    local = in_process(args.model, args.calls)
    http = over_http(args.model, args.clients, args.seconds, args.rate)
    print(f"in process ({args.calls} calls each): one Surrogate.predict p50 {local['predict']['p50_ms']:.3f} ms, "
          f"p99 {local['predict']['p99_ms']:.3f} ms")
    for name in CASES:
        r = local[name]
        print(f"  plan {name:22s} p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  ({r['ratio_to_predict_p50']:.1f}x one predict)"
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
