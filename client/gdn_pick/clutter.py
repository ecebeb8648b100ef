"""`gdn pick --clutter`: clear a cluttered table one target at a time, grasps from the service.

Per scene: a `ClutterScene` with N objects, N drawn in objects_min … objects_max (seeded): N
test-split objects of the categories, the single pick's catalogue and split
(`gdn_sim.objects.default_test_objects`), of N distinct categories while there are enough, then
rounds (tries) until the table is clear, 2 N grasps were executed, or no object is left to try:

1. observe: one RGB-D image with PyBullet's segmentation of the scene as it now is; the robot's
   own pixels are dropped (a perception stack masks the arm out by its kinematics);
2. choose the target: among the objects on the table with at least `MIN_VISIBLE_PIXELS` pixels
   in view and fewer than `tries` tries, the one with the fewest failed tries, then the most
   pixels in view (the most exposed: the least occluded, the fullest cloud), then the first in
   the scene's order. After a failure the next round moves on to another object when there is
   one, coming back to the failed one later (a neighbour gone may have freed it);
3. request: the target's pixels are the object, every other valid pixel (the other objects,
   the table, the tray) the scene (`scene_points`; with `input="depth"` the depth image with
   the robot's pixels zeroed, the target's mask and `depth.scene`), the table at its known
   height (or `table="estimate"`: the service fits it to the scene);
4. execute: `executor.pick` down the ranked list as the single pick does, the other objects
   obstacles of the planner, but without placing (`place=False`): the pick ends with the
   target held at the top of the 50 cm lift;
5. classify (`CAUSES`): success (the target held at the top of the lift: its lowest point over
   `HELD_MIN_HEIGHT` and a finger touching it, read from the simulation), no_grasp, no_ik,
   arm_collision (nothing moved), missed, slipped (as the single pick's `outcomes`), and
   wrong_object (the fingers closed on another object); with, per try, the objects it
   disturbed (moved more than 2 cm or turned more than 15°), knocked off the table (lost)
   or lifted along with the target;
6. rest (`ClutterScene.rest`): the held objects are taken away, the arm goes home, the rest
   settle, and the next round observes the scene as it was left.

`report.summarise_clutter` sums the scenes up: clearance rate (objects cleared / objects),
success per execution, failures by cause.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gdn_client.sdk import GraspClient
from gdn_core.camera import depth_to_points
from gdn_pick.camera import CameraConfig, Sensing, body_observation
from gdn_pick.clutter_scene import ClutterScene
from gdn_pick.executor import pick
from gdn_pick.outcomes import Outcome
from gdn_pick.pick import (
    TRY_SEED_STRIDE,
    request_options,
    sensing_for,
    with_grasps_per_request,
)
from gdn_pick.pictures import render_trial_png
from gdn_pick.report import CLUTTER_CAUSES, NO_GRASP, WRONG_OBJECT, summarise_clutter
from gdn_pick.scene import TABLE_TOP_Z
from gdn_sim.objects import CATEGORIES as CAT10
from gdn_sim.objects import ObjectSpec, default_test_objects
from gdn_sim.sensor import observe, sensor_named

CAUSES = CLUTTER_CAUSES
TABLES = ("known", "estimate")
MIN_VISIBLE_PIXELS = 200  # fewer pixels in view: not a target this round (a cloud too thin)
HELD_MIN_HEIGHT = 0.10  # m: a held object's lowest point at least this far above the table
DISTURBED_SHIFT = 0.02  # m: a neighbour's centre of mass moved farther was disturbed
DISTURBED_TURN = np.deg2rad(15.0)  # rad: or turned more
LIFTED_ALONG_RISE = 0.10  # m: a neighbour whose centre of mass rose more came up with the target
_OBJECT_STREAM = 0xC1  # the draw of a scene's objects: its own stream beside the scene's seed

# what a clutter request sends (a target request has no scene: `gdn pick --input target`)
CLUTTER_INPUTS = ("points", "depth")


@dataclass(frozen=True)
class ClutterConfig:
    categories: tuple[str, ...] = CAT10
    scenes: int = 5  # scene seeds seed … seed + scenes − 1
    objects_min: int = 3
    objects_max: int = 6
    seed: int = 0
    num_grasps: int | None = None  # None: as `PickConfig`'s (100 from a table-aware model)
    top_k: int = 20
    max_attempts: int = 20
    tries: int = 3  # per object
    sampler: str = "ddim"
    guidance: bool = True
    table_guidance: bool = True
    cleaning: bool = True  # as PickConfig.cleaning
    table: str = "known"  # the table at its known height, or "estimate": fitted to the scene
    out: str = "artifacts/pick_clutter"
    gui: bool = False
    png: bool = True  # a PNG per executed try
    camera_roll_deg: float = 0.0
    input: str = "points"
    # the camera and segmenter the scene is seen through (`gdn_sim.sensor.SENSORS`)
    sensor: str = "ideal"

    def __post_init__(self) -> None:
        if self.input not in CLUTTER_INPUTS:
            raise ValueError(f"input must be one of {CLUTTER_INPUTS}, got {self.input!r}")
        sensor_named(self.sensor)
        if self.table not in TABLES:
            raise ValueError(f"table must be one of {TABLES}, got {self.table!r}")
        if not 1 <= self.objects_min <= self.objects_max:
            raise ValueError(
                f"need 1 ≤ objects_min ≤ objects_max, got {self.objects_min}, {self.objects_max}"
            )
        if self.scenes < 1 or self.tries < 1:
            raise ValueError("scenes and tries must be ≥ 1")


def scene_objects(cfg: ClutterConfig, scene_seed: int) -> list[ObjectSpec]:
    """The objects of the scene with seed scene_seed: N ~ U{objects_min … objects_max}
    test-split objects, of N distinct categories while the categories suffice."""
    rng = np.random.default_rng((_OBJECT_STREAM, scene_seed))
    pools = default_test_objects(cfg.categories)
    for category, specs in pools.items():
        if not specs:
            raise ValueError(f"no test-split object of category {category!r}")
    available = sum(len(v) for v in pools.values())
    n = int(rng.integers(cfg.objects_min, cfg.objects_max + 1))
    if n > available:
        raise ValueError(f"{n} objects asked, the categories have {available} test objects")
    chosen: list[ObjectSpec] = []
    while len(chosen) < n:
        left = [c for c in cfg.categories if any(s not in chosen for s in pools[c])]
        fresh = [c for c in left if not any(s.category == c for s in chosen)]
        picks = fresh if fresh else left
        categories = rng.choice(len(picks), min(n - len(chosen), len(picks)), replace=False)
        for k in categories:
            specs = [s for s in pools[picks[k]] if s not in chosen]
            chosen.append(specs[int(rng.integers(len(specs)))])
    return chosen


def choose_target(
    scene: ClutterScene, segmentation: np.ndarray, objects: list[dict[str, Any]], tries: int
) -> tuple[int | None, dict[int, int]]:
    """The round's target (module docstring, step 2) or None, and every present object's
    pixels in view."""
    visible = {i: int((segmentation == scene.bodies[i]).sum()) for i in scene.present}
    candidates = [
        i for i in scene.present if visible[i] >= MIN_VISIBLE_PIXELS and objects[i]["tries"] < tries
    ]
    if not candidates:
        return None, visible
    # an object still on the table failed every try it had
    return min(candidates, key=lambda i: (objects[i]["tries"], -visible[i], i)), visible


def clutter_request(
    scene: ClutterScene,
    image: tuple[np.ndarray, np.ndarray, np.ndarray],
    form: str,
    sensing: Sensing | None = None,
) -> tuple[str, tuple[Any, ...], dict[str, Any], dict[str, int]]:
    """What a round sends of the target (the scene's selected object) from the round's image
    (rgb, depth, segmentation): the SDK method's name, its positional arguments and scene
    options, and the pixel counts (target, scene, robot).

    points: the target's back-projected pixels and, as scene_points, those of every other valid
    pixel but the robot's; depth: the depth image with the robot's pixels zeroed, the target's
    mask and depth.scene (the service back-projects the same two clouds). With `sensing` the
    depth and the target's mask are its camera's and segmenter's (the robot's own pixels stay
    known: the controller renders its arm)."""
    _, depth, segmentation = image
    camera = scene.camera
    robot = segmentation == scene.panda.body
    target = segmentation == scene.object
    if sensing is not None:
        depth, target = observe(depth, target, camera.intrinsics, sensing.sensor, sensing.rng)
        target &= ~robot
    valid = depth > 0
    surround = valid & ~target & ~robot
    counts = {
        "target_points": int((valid & target).sum()),
        "scene_points": int(surround.sum()),
        "robot_pixels": int(robot.sum()),
    }
    if form == "depth":
        sent = np.where(robot, 0.0, depth).astype(np.float32)
        args = (sent, camera.intrinsics, target, camera.T_base_camera)
        return "grasps_from_depth", args, {"scene": True}, counts
    points = depth_to_points(np.where(target, depth, 0.0), camera.intrinsics).astype(np.float64)
    scene_points = depth_to_points(np.where(surround, depth, 0.0), camera.intrinsics)
    return (
        "grasps",
        (points, camera.T_base_camera),
        {"scene_points": scene_points},
        counts,
    )


def _moved(scene: ClutterScene, i: int, com: np.ndarray, quat: np.ndarray) -> bool:
    turn = 2.0 * np.arccos(np.clip(abs(float(np.dot(quat, scene.orientation(i)))), 0.0, 1.0))
    return bool(np.linalg.norm(scene.com(i) - com) > DISTURBED_SHIFT or turn > DISTURBED_TURN)


def image_observation(scene: ClutterScene, image: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Any:
    """The target's `Observation` in the round's image (for its picture)."""
    return body_observation(*image, scene.camera, scene.object)


def run_try(
    client: GraspClient,
    scene: ClutterScene,
    target: int,
    seed: int,
    cfg: ClutterConfig,
    png: Path,
    image: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> dict[str, Any]:
    """One round on `target` (steps 3–6 of the module docstring) from the observation `image`
    (rgb, depth, segmentation); the try's record."""
    scene.select(target)
    ids = scene.specs
    options = request_options(cfg, seed)
    if cfg.table == "estimate":
        options["table"] = {"estimate": True, "guide": cfg.table_guidance}
    sensing = sensing_for(cfg.sensor, seed)
    method, args, scene_options, counts = clutter_request(scene, image, cfg.input, sensing)
    t0 = time.perf_counter()
    result = getattr(client, method)(*args, **scene_options, **options)
    latency_ms = 1000.0 * (time.perf_counter() - t0)
    others = [i for i in scene.present if i != target]
    before = {i: (scene.com(i), scene.orientation(i)) for i in scene.present}
    report = pick(scene, result.poses, cfg.max_attempts, place=False)
    executed = report.executed
    outcome = report.pick_outcome
    cause = NO_GRASP if outcome is None else outcome.value
    held = wrong = None
    taken: dict[int, str] = {}
    lost: list[int] = []
    disturbed: list[int] = []
    if executed is not None:
        if outcome is Outcome.MISSED:
            # both fingers on another object: the hand went for the target and closed on it
            wrong = next((i for i in others if scene.fingers_touching(i) == 2), None)
            if wrong is not None:
                cause = WRONG_OBJECT
        elif outcome is Outcome.SUCCESS:
            held = {
                "lowest_z": scene.lowest_z(target),
                "fingers_touching": scene.fingers_touching(target),
                "com": scene.com(target).tolist(),
            }
            if held["lowest_z"] - TABLE_TOP_Z < HELD_MIN_HEIGHT or not held["fingers_touching"]:
                cause = Outcome.SLIPPED.value  # the simulation has the last word
            else:
                taken[target] = "picked"
                for i in others:
                    if scene.com(i)[2] - before[i][0][2] > LIFTED_ALONG_RISE:
                        taken[i] = "lifted_along"
        if cfg.png:
            render_trial_png(scene, image_observation(scene, image), result.poses[executed], png)
        lost = scene.rest(taken)
        disturbed = [i for i in others if i in scene.present and _moved(scene, i, *before[i])]
    return {
        "object_id": ids[target].object_id,
        "category": ids[target].category,
        "request_seed": seed,
        "input": cfg.input,
        **counts,
        "returned": len(result.poses),
        "rejected_scene": result.response.counts.rejected_scene,
        "attempts": len(report.attempts),
        "looked_at": [a.result.outcome.value for a in report.attempts],
        "skipped": report.skipped_by_reason,
        "executed": executed is not None,
        "executed_rank": None if executed is None else executed + 1,
        "outcome": cause,
        "success": cause == Outcome.SUCCESS.value,
        "held": held,
        "wrong_object": None if wrong is None else ids[wrong].object_id,
        "lifted_along": [ids[i].object_id for i, why in taken.items() if why == "lifted_along"],
        "lost": [ids[i].object_id for i in lost],
        "disturbed": [ids[i].object_id for i in disturbed],
        "latency_ms": latency_ms,
        "server_ms": result.response.timings_ms.total,
        "png": str(png) if executed is not None and cfg.png else None,
        "grasp": None if executed is None else result.poses[executed].tolist(),
    }


def run_scene(
    client: GraspClient, specs: list[ObjectSpec], scene_seed: int, cfg: ClutterConfig, out: Path
) -> dict[str, Any]:
    """One clutter scene, picked until clear, 2 N executions, or nothing left to try."""
    t0 = time.perf_counter()
    n = len(specs)
    objects: list[dict[str, Any]] = [
        {
            "object_id": s.object_id,
            "category": s.category,
            "status": "left",
            "tries": 0,
            "outcomes": [],
            "picked_on_try": None,
            "first_visible_pixels": None,
        }
        for s in specs
    ]
    tries: list[dict[str, Any]] = []
    executions = 0
    camera = CameraConfig(roll_deg=cfg.camera_roll_deg)
    with ClutterScene(specs, seed=scene_seed, camera=camera, gui=cfg.gui) as scene:
        placements = scene.placements
        while True:
            if not scene.present:
                stop = "clear"
                break
            if executions >= 2 * n:
                stop = "executions"
                break
            image = scene.render()
            target, visible = choose_target(scene, image[2], objects, cfg.tries)
            for i, pixels in visible.items():
                if objects[i]["first_visible_pixels"] is None:
                    objects[i]["first_visible_pixels"] = pixels
            if target is None:
                stop = "no_target"
                break
            k = len(tries)
            png = out / f"scene{scene_seed}_try{k + 1}_{specs[target].object_id}.png"
            record = run_try(
                client, scene, target, scene_seed + TRY_SEED_STRIDE * k, cfg, png, image
            )
            obj = objects[target]
            obj["tries"] += 1
            obj["outcomes"].append(record["outcome"])
            record.update(
                {"try": k + 1, "object_try": obj["tries"], "visible_pixels": visible[target]}
            )
            tries.append(record)
            executions += record["executed"]
            if record["success"]:
                obj["picked_on_try"] = obj["tries"]
            for i, why in scene.removed.items():
                if objects[i]["status"] == "left":
                    objects[i]["status"] = why
        left_over = {specs[i].object_id: scene.com(i).tolist() for i in scene.present}
    counts = {s: sum(o["status"] == s for o in objects) for s in ("picked", "lifted_along")}
    cleared = counts["picked"] + counts["lifted_along"]
    successes = sum(t["success"] for t in tries)
    return {
        "seed": scene_seed,
        "objects": objects,
        "tries": tries,
        "n_objects": n,
        "executions": executions,
        "successes": successes,
        "picked": counts["picked"],
        "lifted_along": counts["lifted_along"],
        "lost": sum(o["status"] == "lost" for o in objects),
        "left": sum(o["status"] == "left" for o in objects),
        "cleared": cleared,
        "clearance_rate": cleared / n,
        "success_per_execution": successes / executions if executions else 0.0,
        "stop": stop,
        "placements": placements,
        "left_on_table": left_over,
        "wall_time_s": time.perf_counter() - t0,
    }


def run_clutter(cfg: ClutterConfig, url: str) -> dict[str, Any]:
    """Every scene of cfg against the service at url; the report (scenes, rates, causes)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(cfg.seed + s, scene_objects(cfg, cfg.seed + s)) for s in range(cfg.scenes)]
    scenes = []
    t0 = time.perf_counter()
    with GraspClient(url, timeout=60.0) as client:
        cfg = with_grasps_per_request(cfg, client)
        for scene_seed, specs in tqdm(jobs, desc="clutter", unit="scene"):
            scenes.append(run_scene(client, specs, scene_seed, cfg, out))
    return {
        "config": asdict(cfg),
        "url": url,
        "scenes": scenes,
        **summarise_clutter(scenes),
        "wall_time_s": time.perf_counter() - t0,
    }
