"""A load generator for the planner's HTTP API (run as its own process by ``bench_api.py``).

    python scripts/loadgen.py URL --clients 50 --seconds 10 [--rate 4] [--path /v1/plan] [--body JSON]

``--clients`` concurrent clients, each on its own keep-alive connection. With ``--rate R`` every client
sends R requests per second on a fixed schedule (open loop: a slow answer does not slow the schedule, so
queueing shows in the latencies); with ``--rate 0`` each client sends its next request as soon as the last
is answered (closed loop: the server's capacity). Prints one JSON object: requests, errors, throughput
and latency percentiles (ms), measured from the scheduled send time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time

import aiohttp
import numpy as np


async def client(session: aiohttp.ClientSession, url: str, body: bytes, rate: float, until: float, offset: float,
                 lat: list[float], errors: list[str]) -> None:
    period = 1.0 / rate if rate > 0 else 0.0
    next_t = time.perf_counter() + offset
    while True:
        if period:
            delay = next_t - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
        start = next_t if period else time.perf_counter()
        if start > until:
            return
        try:
            async with session.post(url, data=body, headers={"content-type": "application/json"}) as r:
                await r.read()
                if r.status != 200:
                    errors.append(f"HTTP {r.status}")
        except aiohttp.ClientError as exc:
            errors.append(type(exc).__name__)
        lat.append(time.perf_counter() - start)
        next_t += period


async def run(url: str, clients: int, seconds: float, rate: float, body: bytes) -> dict:
    lat: list[float] = []
    errors: list[str] = []
    connector = aiohttp.TCPConnector(limit=clients)
    async with aiohttp.ClientSession(connector=connector, timeout=aiohttp.ClientTimeout(total=30)) as session:
        for _ in range(3):  # warm-up: open connections, first requests
            async with session.post(url, data=body, headers={"content-type": "application/json"}) as r:
                await r.read()
        tic = time.perf_counter()
        until = tic + seconds
        spread = (1.0 / rate) if rate > 0 else 0.0
        await asyncio.gather(*(client(session, url, body, rate, until, spread * k / clients, lat, errors) for k in range(clients)))
        wall = time.perf_counter() - tic
    ms = 1e3 * np.asarray(lat)
    return {"clients": clients, "rate_per_client": rate, "seconds": seconds, "requests": len(lat), "errors": len(errors),
            "error_kinds": sorted(set(errors))[:5], "throughput_rps": len(lat) / wall,
            "p50_ms": float(np.percentile(ms, 50)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("url")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=4.0, help="requests per second per client (0: closed loop)")
    ap.add_argument("--path", default="/v1/plan")
    ap.add_argument("--body", default='{"params": {"support": "partial", "offset_mm": 1.0}, "indentation_mm": 6}')
    args = ap.parse_args()
    out = asyncio.run(run(args.url.rstrip("/") + args.path, args.clients, args.seconds, args.rate, args.body.encode()))
    out["path"] = args.path
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
