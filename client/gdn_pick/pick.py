"""`gdn pick`: the product's main job — pick objects with grasps from the service, in PyBullet.

Per trial: a table-top scene with one test-split object in a random stable pose (`PickScene`),
then up to `tries` tries, closed loop: one RGB-D observation of the scene as it is, one request
through the SDK (the object's cloud and `T_base_camera`, or with `input="depth"` the rendered
depth image, its intrinsics and the object's mask, which the service back-projects),
`executor.pick` down the ranked list, a PNG (`pictures`) and, when asked, the floating-hand
comparison (`floating_check`); a failed
execution leaves the object where it ended, and the next try sees it there. The service is
started with the shipped model (a uvicorn subprocess on loopback) unless a URL is given;
`report` sums the trials up.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gdn_client.sdk import GraspClient, GraspResult, GraspServiceError
from gdn_core.model_metadata import knows_the_table
from gdn_pick.camera import CameraConfig, Observation, Sensing
from gdn_pick.executor import pick
from gdn_pick.floating_check import compare_floating
from gdn_pick.pictures import record_pick_gif, render_trial_png
from gdn_pick.report import NO_GRASP, summarise
from gdn_pick.scene import TABLE_TOP_Z, PickScene
from gdn_sim.objects import CATEGORIES as CAT10  # the ten procedural categories
from gdn_sim.objects import default_test_objects
from gdn_sim.sensor import sensor_named

TABLE_MODEL_GRASPS = 100
FLOATING_GRASPS = 1000

# Request seeds of a trial's tries: seed, seed + stride, … (distinct from other trials' seeds).
TRY_SEED_STRIDE = 1_000_003
INPUTS = ("points", "depth", "target")


def with_grasps_per_request(cfg: Any, client: GraspClient) -> Any:
    """`cfg` (a pick's or a clutter pick's config) with `num_grasps` set where it is None: the
    served model's metadata says whether it knows the table (TABLE_MODEL_GRASPS), else the
    floating model's many (FLOATING_GRASPS), most of which the table's filter rejects."""
    if cfg.num_grasps is not None:
        return cfg
    table_model = knows_the_table(client.model()["metadata"])
    return replace(cfg, num_grasps=TABLE_MODEL_GRASPS if table_model else FLOATING_GRASPS)


@dataclass(frozen=True)
class PickConfig:
    categories: tuple[str, ...] = CAT10
    poses: int = 5  # trials per category (scene seeds 0 … poses − 1)
    seed: int = 0
    # Grasps per request; None: 100 from a model that knows the table
    # (`gdn_core.model_metadata.knows_the_table`), else 1000: a model of floating objects samples
    # grasps from every side, and on a table most of them reach into it (92 of 100 on a lying
    # shampoo bottle), so only the service's limit leaves the ranking enough on the free side.
    num_grasps: int | None = None
    top_k: int = 20  # the ranked list the robot goes down
    max_attempts: int = 20
    # closed loop: after a failed execution re-observe, ask again and retry, up to this many
    tries: int = 3
    sampler: str = "ddim"
    guidance: bool = True
    table_guidance: bool = True  # the table's half-space cost in the guidance (request table.guide)
    cleaning: bool = True  # the service's default cleaning; off: its table and part stages off
    out: str = "artifacts/pick"
    gui: bool = False
    gif: bool = True  # a GIF of the first successful pick
    # Run the floating-hand test on every returned grasp and execute each one it holds: a
    # diagnosis of the executor's own failures, some seconds per grasp.
    compare_floating: bool = False
    # the scene camera turned about its optical axis (`CameraConfig.roll_deg`)
    camera_roll_deg: float = 0.0
    # what a request sends: the object's back-projected points, the depth image + its mask, or
    # (target) the whole depth image and a pixel of the object, no mask: the service segments it
    input: str = "points"
    # the camera and segmenter the scene is seen through (`gdn_sim.sensor.SENSORS`)
    sensor: str = "ideal"

    def __post_init__(self) -> None:
        if self.input not in INPUTS:
            raise ValueError(f"input must be one of {INPUTS}, got {self.input!r}")
        sensor_named(self.sensor)


# The sensor noise's own stream of a try: (request seed, this), apart from the request's seed.
SENSOR_STREAM = 0x5E45


# A target request's view: the pixels within this depth (m) of the camera (the table and the
# object, not the room behind).
TARGET_MAX_DEPTH = 1.5


def object_pixel(obs: Observation, body: int) -> tuple[float, float]:
    """(u, v) of the object's pixel nearest the middle of its pixels with depth (where a user
    would click, or a detector's box centre would fall)."""
    rows, cols = np.nonzero((obs.segmentation == body) & (obs.depth > 0))
    if not len(rows):
        raise ValueError("the object is out of sight")
    k = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
    return float(cols[k]), float(rows[k])


def sensing_for(name: str, seed: int) -> Sensing | None:
    """The sensor model `name` with its noise drawn from the try's seed; None for the ideal
    sensor (the perfect view, as rendered)."""
    if name == "ideal":
        return None
    return Sensing(sensor_named(name), np.random.default_rng([seed, SENSOR_STREAM]))


@contextmanager
def local_service(model_dir: Path | None = None, timeout: float = 60.0) -> Iterator[str]:
    """The service (`gdn_service.local.LocalServer`) on a free loopback port; yields its URL."""
    from gdn_service.local import LocalServer

    with LocalServer(model_dir) as server:
        server.wait_ready(timeout)
        yield server.url


def request_options(cfg: Any, seed: int) -> dict[str, Any]:
    """The request's options of a try (a `PickConfig`'s, or a `ClutterConfig`'s: the same
    fields): grasps, ranked list, seed, sampler, guidance, the table at its known height, and
    with cfg.cleaning off the cleaning's default stages turned off."""
    options = dict(
        num_grasps=cfg.num_grasps,
        top_k=cfg.top_k,
        seed=seed,
        sampler={"method": cfg.sampler},
        guidance={"enabled": cfg.guidance},
        table={"height": TABLE_TOP_Z, "guide": cfg.table_guidance},
    )
    if not cfg.cleaning:
        options["cleaning"] = {"table": False, "detached": False}
    return options


def run_try(
    client: GraspClient, scene: PickScene, seed: int, cfg: PickConfig, png: Path
) -> dict[str, Any]:
    """One try: observe the scene as it is, request grasps, execute down the ranked list."""
    obs = scene.observe(sensing_for(cfg.sensor, seed))
    options = request_options(cfg, seed)
    t0 = time.perf_counter()
    if not len(obs.points_camera):  # nothing of the object in sight: nothing to ask about
        result, refused = None, "the object is out of the camera's sight"
    elif cfg.input == "depth":
        # the service back-projects the mask's pixels: the same cloud as obs.points_camera
        result, refused = _refusable(
            lambda: client.grasps_from_depth(
                obs.depth, obs.intrinsics, obs.mask, obs.T_base_camera, **options
            )
        )
    elif cfg.input == "target":
        result, refused = _target_try(client, obs, scene.object, options)
    else:
        result, refused = _refusable(
            lambda: client.grasps(obs.points_camera, obs.T_base_camera, **options)
        )
    latency_ms = 1000.0 * (time.perf_counter() - t0)
    poses = np.empty((0, 4, 4)) if result is None else result.poses
    # no grasp returned: an empty report, whose pick_outcome (None) is NO_GRASP
    report = pick(scene, poses, cfg.max_attempts)
    executed = report.executed
    if executed is not None:
        render_trial_png(scene, obs, poses[executed], png)
    floating = None
    if cfg.compare_floating and len(poses):
        floating = compare_floating(scene, poses, seed, report)
    outcome = report.pick_outcome
    return {
        "request_seed": seed,
        "input": cfg.input,
        "sensor": cfg.sensor,
        "points": len(obs.points_camera),
        "returned": len(poses),
        "attempts": len(report.attempts),
        "looked_at": [a.result.outcome.value for a in report.attempts],
        "skipped": report.skipped_by_reason,
        "outcome": NO_GRASP if outcome is None else outcome.value,
        "success": report.success,
        "latency_ms": latency_ms,
        "server_ms": None if result is None else result.response.timings_ms.total,
        "refused": refused,
        "png": str(png) if executed is not None else None,
        "executed_rank": None if executed is None else executed + 1,
        "grasp": None if executed is None else poses[executed].tolist(),
        "floating_check": floating,
    }


def _refusable(request: Callable[[], GraspResult]) -> tuple[GraspResult | None, str | None]:
    """(request()'s result, None), or (None, the service's reason) when it refuses the view (a
    422: a target on the table, or a view with too few of the object's points left, say after
    a miss knocked it out of the camera's sight): the try returns no grasp."""
    try:
        return request(), None
    except GraspServiceError as refused:
        if refused.status != 422:
            raise
        return None, str(refused)


def _target_try(
    client: GraspClient, obs: Observation, body: int, options: dict[str, Any]
) -> tuple[GraspResult | None, str | None]:
    """A mask-free request at the middle pixel of the object's own pixels (`_refusable`)."""
    try:
        pixel = object_pixel(obs, body)
    except ValueError as unseen:  # no pixel to point at: no request
        return None, str(unseen)
    return _refusable(
        lambda: client.grasps_at(
            obs.depth,
            obs.T_base_camera,
            obs.intrinsics,
            pixel=pixel,
            max_depth=TARGET_MAX_DEPTH,
            **options,
        )
    )


def run_trial(client: GraspClient, spec: Any, seed: int, cfg: PickConfig, out: Path) -> dict:
    """One pick, closed loop: up to `cfg.tries` tries, each observing the scene as the last one
    left it (the object moved by a miss, dropped by a slip) and asking the service again with
    a new seed; it stops at the first success or when the object is off the table. The trial's
    fields are its last try's, with every try listed and counts summed over them."""
    camera = CameraConfig(roll_deg=cfg.camera_roll_deg)
    tries: list[dict[str, Any]] = []
    with PickScene(spec, seed=seed, gui=cfg.gui, camera=camera) as scene:
        for k in range(cfg.tries):
            # try 0 keeps the open-loop seed, so first-try figures compare with earlier runs
            png = out / (
                f"{spec.object_id}_pose{seed}" + ("" if k == 0 else f"_try{k + 1}") + ".png"
            )
            tries.append(run_try(client, scene, seed + TRY_SEED_STRIDE * k, cfg, png))
            if tries[-1]["success"] or k + 1 == cfg.tries or not scene.rest_in_place():
                break
    last = tries[-1]
    return {
        **last,
        "object_id": spec.object_id,
        "category": spec.category,
        "pose_seed": seed,
        "tries": tries,
        "first_try_success": tries[0]["success"],
        "attempts": sum(t["attempts"] for t in tries),
        "looked_at": [o for t in tries for o in t["looked_at"]],
        "skipped": {r: sum(t["skipped"][r] for t in tries) for r in last["skipped"]},
        "grasps_requested": cfg.num_grasps * len(tries),
        "latency_ms": float(np.mean([t["latency_ms"] for t in tries])),
    }


def run_picks(cfg: PickConfig, url: str) -> dict[str, Any]:
    """Every trial of cfg against the service at url; the report (trials, rates, timings)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    by_category = default_test_objects(cfg.categories)
    jobs = []
    for category in cfg.categories:
        specs = by_category[category]
        if not specs:
            raise ValueError(f"no test-split object of category {category!r}")
        for k in range(cfg.poses):
            # a different test object per pose when the category has several
            jobs.append((specs[k % len(specs)], cfg.seed + k))
    trials = []
    t0 = time.perf_counter()
    with GraspClient(url, timeout=60.0) as client:
        cfg = with_grasps_per_request(cfg, client)
        for spec, seed in tqdm(jobs, desc="picks", unit="trial"):
            trials.append(run_trial(client, spec, seed, cfg, out))
    gif = None
    # the GIF re-runs a pick from the fresh scene: only a first-try success replays as it ran
    first = next((t for t in trials if t["first_try_success"]), None)
    if cfg.gif and first is not None:
        spec = next(s for s, seed in jobs if s.object_id == first["object_id"])
        gif = out / "pick.gif"
        record_pick_gif(spec, first["pose_seed"], np.array(first["grasp"]), gif)
    return {
        "config": asdict(cfg),
        "url": url,
        "trials": trials,
        **summarise(trials),
        "gif": None if gif is None else str(gif),
        "wall_time_s": time.perf_counter() - t0,
    }
