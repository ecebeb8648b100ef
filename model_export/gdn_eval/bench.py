"""`gdn bench`: the service's speed and memory over real HTTP, against the torch-eager reference.

Setup: one uvicorn worker with one intra-op thread, a real 1024-point partial view of
a test-split object, 100 grasps, the service's default sampler (DDIM(10), η = 1, α = 0.5:
`gdn_inference.sampling.service_sampler`) + guidance (K = 3, M = 2) + table filter. Measured in
one run: end-to-end latency (p50/p99), DDPM(100) latency, the torch-eager reference's sampling
time on the same cloud and settings, the per-stage breakdown the service reports, throughput with
2 workers, RSS per worker, start-to-ready time, and how latency grows with num_grasps and with the
cloud's size. Writes JSON and BENCHMARKS.md (with the machine and the date).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import platform
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from gdn_core import defaults
from gdn_inference.sampling import service_guidance, service_sampler
from gdn_service.local import LocalServer
from gdn_service.validate import points_to_b64

BENCH_REQUEST = {
    "num_grasps": 100,
    "sampler": {"method": "ddim", "steps": 10},
    "guidance": {
        "enabled": True,
        "steps_at_zero": defaults.GUIDANCE_EXTRA_STEPS,
        "inner_steps": defaults.GUIDANCE_INNER_STEPS,
    },
    "table": {"filter": True},
}


def bench_view(seed: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
    """A rendered partial view of a test-split mug: raw camera-frame points, T_world_camera."""
    from gdn_sim import objects, views

    spec = objects.default_test_objects(("mug",))["mug"][0]
    mesh = objects.load_mesh(spec)
    (T, K), *_ = views.sample_camera_poses(1, np.random.default_rng(seed), width=400, height=400)
    return views.render_view(mesh, T, K).points_camera, T, spec.object_id


# One worker process, one intra-op thread (and no BLAS threads) per request, 4 in flight.
_SERVER_ENV = {
    "GDN_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "GDN_MAX_CONCURRENCY": "4",
}


def _start(model_dir: Path, workers: int, providers: str = "cpu") -> LocalServer:
    # GDN_PROVIDERS: the sessions' execution providers (cuda: untested here, no GPU was lent)
    env = {**_SERVER_ENV, "GDN_PROVIDERS": providers}
    server = LocalServer(model_dir, workers=workers, env=env)
    try:
        server.wait_ready(120.0, streak=20)  # 20 in a row: every worker is up
    except BaseException:
        server.stop()
        raise
    return server


def worker_rss_mb(server: LocalServer) -> list[float]:
    """VmRSS of the serving processes (the workers, or the single process)."""
    pid = server.proc.pid
    pids = [pid]
    children = Path(f"/proc/{pid}/task/{pid}/children")
    if children.exists():
        # uvicorn --workers forks a process per worker (and a resource tracker)
        pids = [int(p) for p in children.read_text().split()] or pids
    out = []
    for pid in pids:
        if b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes():
            continue  # multiprocessing's helper, not a worker
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out.append(int(line.split()[1]) / 1024.0)
    return out


def _latencies(url: str, body: dict, n: int) -> tuple[np.ndarray, list[dict]]:
    times, timings = [], []
    with httpx.Client(base_url=url, timeout=60) as client:
        for k in range(n):
            t0 = time.perf_counter()
            r = client.post("/v1/grasps", json={**body, "seed": k})
            times.append(time.perf_counter() - t0)
            if r.status_code != 200:
                raise RuntimeError(f"bench request failed: {r.status_code} {r.text[:300]}")
            timings.append(r.json()["timings_ms"])
    return 1000.0 * np.array(times), timings


def _scaling_row(url: str, body: dict, n: int) -> dict[str, Any]:
    """p50 / p90 / p99 of n requests and the mean of each stage the service reports (where a
    scaling table's cost grows)."""
    ms, timings = _latencies(url, body, n)
    stages = {k: float(np.mean([t[k] for t in timings])) for k in timings[0]}
    return {**_summary(ms), "stages_ms": stages}


def _summary(ms: np.ndarray) -> dict[str, float]:
    q = {f"p{k}": float(np.percentile(ms, k)) for k in (50, 90, 99)}
    return {**q, "mean": float(ms.mean()), "n": len(ms)}


class _RecordingSession:
    """An onnxruntime session that keeps each call's feeds, to replay them alone."""

    def __init__(self, session: Any):
        self.session = session
        self.calls: list[tuple[Any, dict[str, np.ndarray]]] = []

    def run(self, output_names: Any, feeds: dict[str, np.ndarray], *args: Any) -> Any:
        self.calls.append((output_names, {k: np.array(v, copy=True) for k, v in feeds.items()}))
        return self.session.run(output_names, feeds, *args)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.session, name)


def model_floor(
    model_dir: Path, body: dict[str, Any], repeats: int = 20, providers: str = "cpu"
) -> dict[str, Any]:
    """What the model alone costs one request: `body` served once in this process (the
    service's `GraspPipeline`, one intra-op thread), every ONNX call it made (the encoder, each
    denoiser call, the evaluator) recorded, then replayed alone `repeats` times. Per session:
    its calls and the median of their summed time (ms); "total_ms": the median over the
    repeats of all of them together — the floor a request's Python, NumPy and HTTP sit on."""
    from gdn_service.pipeline import GraspPipeline
    from gdn_service.schemas import GraspRequest
    from gdn_service.settings import ServiceSettings

    pipeline = GraspPipeline(ServiceSettings(model_dir=model_dir, threads=1, providers=providers))
    model = pipeline.model
    recorders = {"encoder": _RecordingSession(model.encoder)}
    recorders["generator"] = _RecordingSession(model.generator)
    model.encoder, model.generator = recorders["encoder"], recorders["generator"]
    if model.evaluator is not None:
        recorders["evaluator"] = _RecordingSession(model.evaluator.session)
        model.evaluator.session = recorders["evaluator"]
    pipeline.run(GraspRequest.model_validate({**body, "seed": 0}))
    per_session: dict[str, list[float]] = {name: [] for name in recorders}
    totals = []
    for _ in range(repeats):
        total = 0.0
        for name, rec in recorders.items():
            t0 = time.perf_counter()
            for output_names, feeds in rec.calls:
                rec.session.run(output_names, feeds)
            spent = 1000.0 * (time.perf_counter() - t0)
            per_session[name].append(spent)
            total += spent
        totals.append(total)
    out: dict[str, Any] = {
        name: {"calls": len(rec.calls), "ms": float(np.median(per_session[name]))}
        for name, rec in recorders.items()
    }
    return {"sessions": out, "total_ms": float(np.median(totals)), "repeats": repeats}


def closed_loop(
    connect: Callable[[], AbstractContextManager[Callable[[int], Any]]],
    clients: int,
    seconds: float,
    ok_code: Any,
) -> dict[str, Any]:
    """`clients` closed-loop clients (threads), each sending one request after another until
    `seconds` pass: `connect()` opens a client's sender, `send(seed)` makes one request (seeds
    1000 · client + i) and returns its status code (`ok_code` is a success). Requests/s of the
    successes, their count, the others', and the count of each status code (by its str)."""
    ok, errors, codes = [0], [0], {}
    stop = time.perf_counter() + seconds
    lock = threading.Lock()

    def loop(k: int) -> None:
        with connect() as send:
            i = 0
            while time.perf_counter() < stop:
                code = send(1000 * k + i)
                i += 1
                with lock:
                    codes[code] = codes.get(code, 0) + 1
                    (ok if code == ok_code else errors)[0] += 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=loop, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return {"requests_per_s": ok[0] / wall, "ok": ok[0], "errors": errors[0],
            "status_codes": {str(k): v for k, v in codes.items()}, "clients": clients,
            "seconds": wall}  # fmt: skip


def _throughput(url: str, body: dict, clients: int, seconds: float) -> dict[str, Any]:
    """`closed_loop` over REST: POST /v1/grasps with `body` to `url`, status codes as numbers."""

    @contextmanager
    def connect() -> Iterator[Callable[[int], int]]:
        # A connection per request: the kernel hands each new connection to whichever worker
        # accepts first, and a kept-alive one stays there, so 4 kept-alive clients could all
        # share one of the 2 workers (LOADTEST.md, "Found and fixed").
        with httpx.Client(base_url=url, timeout=60, headers={"Connection": "close"}) as client:
            yield lambda seed: client.post("/v1/grasps", json={**body, "seed": seed}).status_code

    return closed_loop(connect, clients, seconds, ok_code=200)


def run_bench(
    model_dir: Path, requests: int = 200, quick: bool = False, providers: str = "cpu"
) -> dict[str, Any]:
    """Every figure of the module docstring; `quick` shrinks the counts (for tests);
    `providers`: the service's GDN_PROVIDERS ("cuda" runs the sessions on a GPU; the
    torch-eager reference stays on the CPU)."""
    from gdn_core.frames import points_camera_to_model
    from gdn_core.pointcloud import preprocess_points
    from gdn_train.reference import TorchReference

    points, T_world_camera, object_id = bench_view()
    # the cloud as the SDK sends it (float32 base64, `points_b64`: the fast path), and as JSON
    # lists of numbers for the row that shows what the lists cost
    pose = T_world_camera.tolist()
    body = {**BENCH_REQUEST, "points_b64": points_to_b64(points), "camera_pose": pose}
    body_lists = {**BENCH_REQUEST, "points": points.tolist(), "camera_pose": pose}
    n = 10 if quick else requests
    out: dict[str, Any] = {
        "object": object_id,
        "raw_points": len(points),
        "providers": providers,
        "cloud_field": "points_b64",
    }
    server = _start(model_dir, workers=1, providers=providers)
    try:
        out["start_to_ready_s"] = server.ready_s
        with httpx.Client(base_url=server.url, timeout=60) as client:
            limits = client.get("/v1/model").raise_for_status().json()["limits"]
        out["providers_in_use"] = limits["providers_in_use"]
        ms, timings = _latencies(server.url, body, n)
        out["ddim10_guided"] = _summary(ms)
        out["stages_ms"] = {k: float(np.mean([t[k] for t in timings])) for k in timings[0]}
        out["ddim10_guided_points_lists"] = _summary(
            _latencies(server.url, body_lists, max(3, n // 4))[0]
        )
        # the learned evaluator's cost: the filter + rank stage of the same request ranked by
        # the heuristic, interleaved with the default's (the evaluator, when the model has one)
        stage = {"default": [], "heuristic": []}
        for _ in range(max(3, n // 4)):
            for name, extra in (("default", {}), ("heuristic", {"ranking": "heuristic"})):
                stage[name] += [
                    t["filter"] for t in _latencies(server.url, {**body, **extra}, 1)[1]
                ]
        out["ranking_filter_ms"] = {k: float(np.median(v)) for k, v in stage.items()}
        ddpm = {**body, "sampler": {"method": "ddpm", "temperature": 0.75}}
        out["ddpm100_guided"] = _summary(_latencies(server.url, ddpm, max(3, n // 10))[0])
        out["by_num_grasps"] = {
            str(g): _scaling_row(server.url, {**body, "num_grasps": g, "top_k": min(10, g)},
                                 max(3, n // 20))
            for g in ((10, 100) if quick else (10, 100, 300, 1000))
        }  # fmt: skip
        rng = np.random.default_rng(0)
        by_points = {}
        for count in (1000, 5000) if quick else (1000, 10_000, 50_000, 200_000):
            idx = rng.choice(len(points), count, replace=count > len(points))
            cloud = points[idx] + rng.normal(0, 5e-4, (count, 3))
            big = {**body, "points_b64": points_to_b64(cloud)}
            by_points[str(count)] = _scaling_row(server.url, big, max(3, n // 20))
        out["by_points"] = by_points
        out["rss_mb_1_worker"] = worker_rss_mb(server)
    finally:
        server.stop()
    # the torch-eager reference: the same cloud, settings and grasp count, in process
    reference = TorchReference(model_dir, threads=1)
    cloud = preprocess_points(points, reference.cfg.model.num_points)
    cloud_model, _ = points_camera_to_model(cloud, T_world_camera)
    # the service's default sampler (the requests above leave it out) and guidance (K=3, M=2)
    settings = service_sampler("gdn", guidance=service_guidance())
    ref = []
    for k in range(max(3, n // 10)):
        t0 = time.perf_counter()
        reference.sample(cloud_model, 100, settings, np.random.default_rng(k))
        ref.append(time.perf_counter() - t0)
    out["torch_reference_sampling"] = _summary(1000.0 * np.array(ref))
    out["speedup_vs_reference"] = (
        out["torch_reference_sampling"]["p50"] / out["ddim10_guided"]["p50"]
    )
    # the model's own floor, in this process and this sitting: the request as a ratio to it
    out["model_floor"] = model_floor(model_dir, body, 5 if quick else 30, providers)
    out["model_floor_ddpm100"] = model_floor(model_dir, ddpm, 3 if quick else 10, providers)
    two = _start(model_dir, workers=2, providers=providers)
    try:
        out["throughput_2_workers"] = _throughput(two.url, body, 4, 3.0 if quick else 30.0)
        # how admission holds up around it: req/s and the share of 503s at 1, 2 and 8 clients
        out["throughput_by_clients"] = {
            str(c): _throughput(two.url, body, c, 1.0 if quick else 10.0)
            for c in ((1, 8) if quick else (1, 2, 8))
        }
        out["rss_mb_2_workers"] = worker_rss_mb(two)
    finally:
        two.stop()
    floor = out["model_floor"]["total_ms"]
    out["floor_ratios"] = {
        "p50": out["ddim10_guided"]["p50"] / floor,
        "p99": out["ddim10_guided"]["p99"] / floor,
        "ddpm100_p50": out["ddpm100_guided"]["p50"] / out["model_floor_ddpm100"]["total_ms"],
        # req/s against what the floor allows the 2 workers (one request each at a time)
        "throughput_share": out["throughput_2_workers"]["requests_per_s"] / (2 * 1000.0 / floor),
    }
    out["machine"] = machine()
    out["date"] = dt.date.today().isoformat()
    return out


def machine() -> str:
    model = next(
        (line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
         if line.startswith("model name")), platform.processor() or "unknown CPU",
    )  # fmt: skip
    return f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def _shed_share(t: dict[str, Any]) -> float:
    """The share of a closed-loop run's requests answered 503 (shed by admission)."""
    total = t["ok"] + t["errors"]
    return t["status_codes"].get("503", 0) / total if total else 0.0


def _other_errors(t: dict[str, Any]) -> int:
    """A closed-loop run's failed requests other than the 503s admission shed."""
    return t["errors"] - t["status_codes"].get("503", 0)


def _headline(r: dict[str, Any]) -> list[tuple[str, float | str | None, str, str]]:
    """(figure, value, unit, target) of a `run_bench` result; a figure an older result lacks is
    None (older results sent the cloud as `points` lists only)."""
    tp = r["throughput_2_workers"]
    lists = r.get("ddim10_guided_points_lists")
    floor, ratios = r.get("model_floor"), r.get("floor_ratios")
    return [
        ("the cloud sent as", f"`{r.get('cloud_field', 'points')}`", "", ""),
        (
            f"DDIM(10) η={defaults.DDIM_ETA:g} α={defaults.DDIM_TEMPERATURE:g} + guidance"
            f" K={defaults.GUIDANCE_EXTRA_STEPS} M={defaults.GUIDANCE_INNER_STEPS} + table,"
            " 100 grasps: p50",
            r["ddim10_guided"]["p50"], "ms", "≤ 50 ms",
        ),
        ("… p99", r["ddim10_guided"]["p99"], "ms", "≤ 80 ms"),
        ("… the cloud as JSON lists (`points`): p50", lists["p50"] if lists else None, "ms", ""),
        ("DDPM(100) + guidance: p50", r["ddpm100_guided"]["p50"], "ms", "≤ 300 ms"),
        ("torch-eager reference (sampling only): p50",
         r["torch_reference_sampling"]["p50"], "ms", ""),
        ("speed-up vs the reference", r["speedup_vs_reference"], "×", "≥ 10×"),
        ("model-only floor (the request's ONNX calls alone, one thread)",
         floor["total_ms"] if floor else None, "ms", ""),
        ("p50 ÷ floor", ratios["p50"] if ratios else None, "×", "≤ 2.5×"),
        ("p99 ÷ floor", ratios["p99"] if ratios else None, "×", "≤ 3.5×"),
        ("DDPM(100) p50 ÷ its floor", ratios["ddpm100_p50"] if ratios else None, "×", "≤ 2.5×"),
        ("throughput (4 clients) ÷ the floor's capacity on 2 cores",
         ratios["throughput_share"] if ratios else None, "×", "≥ 0.40×"),
        ("throughput, 2 workers, 4 clients", tp["requests_per_s"], "req/s", "≥ 30 req/s"),
        ("… their 503s", 100.0 * _shed_share(tp), "%", "0 %"),
        ("… other errors", float(_other_errors(tp)), "", "0"),
        ("RSS per worker (the larger)", max(r["rss_mb_2_workers"]), "MB", "≤ 300 MB"),
        ("start to ready", r["start_to_ready_s"], "s", "≤ 3 s"),
    ]  # fmt: skip


def _figure(value: float | str | None, unit: str) -> str:
    if value is None:
        return "–"
    if isinstance(value, str):
        return value
    digits = 1 if unit in ("×", "req/s", "%", "s") else 0
    if unit == "×" and abs(value) < 1:
        digits = 2  # a share of the floor's capacity
    return f"{value:.{digits}f}{'' if unit in ('×', '%', '') else ' '}{unit}"


def before_after_markdown(before: dict[str, Any], after: dict[str, Any]) -> str:
    """The headline figures of two `run_bench` results side by side (`gdn bench --baseline`:
    an earlier run's JSON against this one), with the change of each."""
    lines = [
        f"Before: `gdn bench` on {before['date']}, {before['machine']}; after: on"
        f" {after['date']}, {after['machine']}.",
        "",
        "| figure | before | after | change | target |",
        "|---|---|---|---|---|",
    ]
    for (name, b, unit, target), (_, a, _, _) in zip(
        _headline(before), _headline(after), strict=True
    ):
        change = "–"
        if isinstance(a, float | int) and isinstance(b, float | int):
            change = f"{a - b:+.1f}" + (f" ({(a - b) / b:+.0%})" if b else "")
        lines.append(f"| {name} | {_figure(b, unit)} | {_figure(a, unit)} | {change} | {target} |")
    return "\n".join([*lines, ""])


def benchmarks_markdown(r: dict[str, Any], before: dict[str, Any] | None = None) -> str:
    """BENCHMARKS.md's generated part from a `run_bench` result, against the issue's targets
    (and, with `before`, an earlier result's figures beside this one's)."""
    rows = [(name, _figure(v, unit), target) for name, v, unit, target in _headline(r)]
    rows.insert(
        -2,
        (
            "learned evaluator: filter + rank stage, minus the heuristic's (median)",
            f"{r['ranking_filter_ms']['default'] - r['ranking_filter_ms']['heuristic']:+.1f} ms"
            f" ({r['ranking_filter_ms']['default']:.1f} against"
            f" {r['ranking_filter_ms']['heuristic']:.1f})",
            "≤ 10 ms",
        ),
    )
    by_clients = {**r.get("throughput_by_clients", {}), "4": r["throughput_2_workers"]}
    field = r.get("cloud_field", "points")
    how = "as the SDK sends it" if field == "points_b64" else "JSON lists"
    lines = [
        f"`gdn bench` on {r['date']}, {r['machine']}. One uvicorn worker with one intra-op",
        f"thread, over real HTTP on loopback; the cloud: a rendered view of {r['object']}",
        f"({r['raw_points']} raw points → 1024), sent as `{field}` ({how})."
        f" Providers (GDN_PROVIDERS={r.get('providers', 'cpu')}): generator on"
        f" {', '.join(r.get('providers_in_use', {}).get('generator', ['CPUExecutionProvider']))}.",
        "",
        "| figure | measured | target |",
        "|---|---|---|",
        *(f"| {a} | {b} | {c} |" for a, b, c in rows),
        "",
        "Per-stage mean (ms, as the service reports them): "
        + ", ".join(f"{k} {v:.1f}" for k, v in r["stages_ms"].items()),
        "",
        "| clients (2 workers, a new connection per request) | req/s | 503s | other errors |",
        "|---|---|---|---|",
        *(
            f"| {c} | {t['requests_per_s']:.1f} | {100 * _shed_share(t):.1f} % |"
            f" {_other_errors(t)} |"
            for c, t in sorted(by_clients.items(), key=lambda kv: int(kv[0]))
        ),
        "",
        *_scaling_table("num_grasps", r["by_num_grasps"]),
        "",
        *_scaling_table("input points", r["by_points"]),
        "",
    ]
    if before is not None:
        lines += ["Against an earlier run (`--baseline`):", "", before_after_markdown(before, r)]
    return "\n".join(lines)


_STAGES = ("preprocess", "encode", "denoise", "guidance", "filter")


def _scaling_table(name: str, rows: dict[str, dict[str, Any]]) -> list[str]:
    """A scaling table's lines: latency, and each stage's mean where the result has them (older
    results recorded latency only)."""
    staged = all("stages_ms" in v for v in rows.values())
    head = f"| {name} | p50 ms | p99 ms |" + (
        "".join(f" {s} ms |" for s in _STAGES) + " outside the stages ms |" if staged else ""
    )
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for k, v in rows.items():
        line = f"| {k} | {v['p50']:.0f} | {v['p99']:.0f} |"
        if staged:
            st = v["stages_ms"]
            line += "".join(f" {st[s]:.1f} |" for s in _STAGES)
            line += f" {v['mean'] - st['total']:.1f} |"
        lines.append(line)
    return lines


# BENCHMARKS.md keeps its hand-written sections: `gdn bench` rewrites only what lies between
# these lines (a file without them gets them, around the whole table, at its top).
MARKDOWN_BEGIN = "<!-- gdn bench: begin (generated; the rest of this file is not) -->"
MARKDOWN_END = "<!-- gdn bench: end -->"


def write_outputs(
    result: dict[str, Any],
    json_path: Path | None,
    md_path: Path | None,
    before: dict[str, Any] | None = None,
) -> None:
    if json_path is not None:
        json_path.write_text(json.dumps(result, indent=1))
    if md_path is None:
        return
    generated = f"{MARKDOWN_BEGIN}\n{benchmarks_markdown(result, before)}\n{MARKDOWN_END}"
    text = md_path.read_text() if md_path.exists() else ""
    if MARKDOWN_BEGIN in text and MARKDOWN_END in text:
        head, rest = text.split(MARKDOWN_BEGIN, 1)
        text = head + generated + rest.split(MARKDOWN_END, 1)[1]
    else:
        text = f"# Benchmarks\n\n{generated}\n" + (f"\n{text}" if text else "")
    md_path.write_text(text)
