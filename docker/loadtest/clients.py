"""Requests/s and the share of 503s of `gdn serve --workers 2` as a new user runs it, against
1, 2, 4, 8 closed-loop clients (issue 22).

The service's defaults (GDN_MAX_CONCURRENCY 2, the admission wait), no OMP_* / *_NUM_THREADS in
the environment (what `gdn serve` itself pins is what counts), the `gdn bench` request (a real
2710-point view as `points` lists, 100 grasps, DDIM(10) + guidance + table), a new connection
per request (`gdn_train.bench._throughput`), clients on the same machine.

    python docker/loadtest/clients.py [--clients 1 2 4 8] [--seconds 15] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from gdn_service.local import LocalServer
from gdn_service.settings import DEFAULT_MODEL_DIR
from gdn_train.bench import BENCH_REQUEST, _throughput, bench_view

THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


def measure(clients: list[int], seconds: float, workers: int = 2) -> dict:
    points, T_world_camera, _ = bench_view()
    body = {**BENCH_REQUEST, "points": points.tolist(), "camera_pose": T_world_camera.tolist()}
    for name in THREAD_VARIABLES:
        os.environ.pop(name, None)
    out: dict = {"workers": workers, "seconds": seconds, "by_clients": {}}
    with tempfile.TemporaryDirectory() as tmp:
        server = LocalServer(
            DEFAULT_MODEL_DIR, workers=workers, serve_cli=True, log=Path(tmp) / "server.log"
        )
        try:
            server.wait_ready(120.0, streak=20)
            _throughput(server.url, body, 2, 3.0)  # warm both workers
            for n in clients:
                r = _throughput(server.url, body, n, seconds)
                total = r["ok"] + r["errors"]
                r["share_503"] = r["status_codes"].get("503", 0) / max(total, 1)
                out["by_clients"][str(n)] = r
                print(f"{n} clients: {r['requests_per_s']:.1f} req/s, 503s {r['share_503']:.1%}")
        finally:
            server.stop()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    result = measure(args.clients, args.seconds)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
