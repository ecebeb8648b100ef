"""`gdn pick --clutter`: the clutter scene, what a round sends, and one small scene cleared through
a real server (the shipped model over REST in-process, and `gdn pick --clutter` over gRPC with
the depth input), checked against the simulation."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pybullet as p
import pytest

from gdn_client.sdk import GraspClient, build_depth_request
from gdn_pick.clutter import (
    CAUSES,
    HELD_MIN_HEIGHT,
    MIN_VISIBLE_PIXELS,
    ClutterConfig,
    choose_target,
    clutter_request,
    run_clutter,
    scene_objects,
)
from gdn_pick.clutter_scene import ClutterScene
from gdn_pick.scene import TABLE_TOP_Z
from gdn_service.depth import depth_clouds
from gdn_service.settings import ServiceSettings
from gdn_sim.objects import CATEGORIES, default_test_objects

pytestmark = pytest.mark.slow  # PyBullet scenes and whole pick episodes

THREE = ClutterConfig(scenes=1, objects_min=3, objects_max=3, png=False)


@pytest.fixture(scope="module")
def clutter_scene():
    with ClutterScene(scene_objects(THREE, 0), seed=0) as scene:
        yield scene


def test_scene_objects_are_distinct_test_objects_of_distinct_categories():
    test_ids = {s.object_id for specs in default_test_objects(CATEGORIES).values() for s in specs}
    cfg = ClutterConfig(objects_min=3, objects_max=6)
    counts = set()
    for seed in range(12):
        specs = scene_objects(cfg, seed)
        counts.add(len(specs))
        assert 3 <= len(specs) <= 6 and {s.object_id for s in specs} <= test_ids
        assert len({s.category for s in specs}) == len(specs)
        assert scene_objects(cfg, seed) == specs  # seeded
    assert len(counts) > 1
    # more objects than categories: distinct objects, categories repeat
    two = ClutterConfig(categories=("mug", "cup"), objects_min=4, objects_max=4)
    specs = scene_objects(two, 0)
    assert len({s.object_id for s in specs}) == 4 and {s.category for s in specs} == {"mug", "cup"}
    with pytest.raises(ValueError, match="objects_min"):
        ClutterConfig(objects_min=4, objects_max=3)
    with pytest.raises(ValueError, match="table must be"):
        ClutterConfig(table="guess")


def test_the_objects_rest_on_the_table_apart_in_view(clutter_scene):
    scene = clutter_scene
    scene.reset()
    assert scene.present == [0, 1, 2] and scene.placements >= 1
    for i in scene.present:
        assert scene.on_table(i) and scene.com(i)[2] > TABLE_TOP_Z
        linear, angular = p.getBaseVelocity(scene.bodies[i], physicsClientId=scene.client)
        assert np.linalg.norm(linear) < 0.01 and np.linalg.norm(angular) < 0.1  # settled
        for j in scene.present:
            if i < j:  # no interpenetration beyond the solver's slop
                contacts = p.getClosestPoints(
                    scene.bodies[i], scene.bodies[j], 0.0, physicsClientId=scene.client
                )
                assert all(-c[8] < 0.003 for c in contacts)
    # near each other: the objects' centres within 35 cm of the cluster's middle
    coms = np.array([scene.com(i)[:2] for i in scene.present])
    assert np.linalg.norm(coms - coms.mean(axis=0), axis=1).max() < 0.35
    # every object in view; the target is the most exposed of them
    _, _, seg = scene.render()
    objects = [{"tries": 0, "status": "left"} for _ in scene.present]
    target, visible = choose_target(scene, seg, objects, tries=3)
    assert min(visible.values()) >= MIN_VISIBLE_PIXELS
    assert visible[target] == max(visible.values())
    # a failed object waits for the others' turn; an exhausted one is no target
    objects[target]["tries"] = 1
    second, _ = choose_target(scene, seg, objects, tries=3)
    assert second != target
    for o in objects:
        o["tries"] = 3
    assert choose_target(scene, seg, objects, tries=3)[0] is None
    # the planner keeps the arm off the other objects, not off the target
    scene.select(target)
    assert set(scene.obstacles.values()) == {scene.bodies[i] for i in scene.present} - {
        scene.bodies[target]
    }


def test_points_and_depth_requests_send_the_same_target_and_scene(clutter_scene):
    scene = clutter_scene
    scene.reset()
    rgb, depth, seg = scene.render()
    scene.select(1)
    name, args, options, counts = clutter_request(scene, (rgb, depth, seg), "points")
    assert name == "grasps"
    points, scene_points = args[0], options["scene_points"]
    target_pixels = (seg == scene.bodies[1]) & (depth > 0)
    robot_pixels = seg == scene.panda.body
    assert len(points) == counts["target_points"] == target_pixels.sum() > 0
    assert len(scene_points) == counts["scene_points"]
    assert counts["robot_pixels"] == robot_pixels.sum()
    # the scene is every other valid pixel: the other objects, the table, the tray; not the robot
    others = (depth > 0) & ~target_pixels & ~robot_pixels
    assert counts["scene_points"] == others.sum()
    assert not set(map(tuple, scene_points)) & set(map(tuple, points))
    name, args, options, depth_counts = clutter_request(scene, (rgb, depth, seg), "depth")
    assert name == "grasps_from_depth" and options == {"scene": True}
    assert depth_counts == counts
    sent, intrinsics, mask, T = args
    assert np.all(sent[robot_pixels] == 0) and np.array_equal(mask, seg == scene.bodies[1])
    request = build_depth_request(sent, intrinsics, mask, T, **options)
    clouds = depth_clouds(request.depth, ServiceSettings())
    served, served_scene = clouds.points, clouds.scene
    np.testing.assert_allclose(served, points, atol=1e-6)
    np.testing.assert_allclose(served_scene, scene_points, atol=1e-6)


def test_a_sensor_model_changes_the_target_and_scene_sent(clutter_scene):
    """Through the harsh sensor the target's mask is its segmenter's (grown onto its
    surroundings) and its depth noisy, the same for the same seed; the robot's pixels stay out
    of both clouds."""
    from gdn_pick.pick import sensing_for

    scene = clutter_scene
    scene.reset()
    image = scene.render()
    scene.select(1)
    _, _, ideal = clutter_request(scene, image, "points")[1:]
    runs = [clutter_request(scene, image, "depth", sensing_for("harsh", 5)) for _ in range(2)]
    (_, args, _, counts), (_, again, _, _) = runs
    np.testing.assert_array_equal(args[2], again[2])  # the mask, for the same seed
    np.testing.assert_array_equal(args[0], again[0])  # the depth
    truth = image[2] == scene.bodies[1]
    assert (args[2] & ~truth).sum() > 0.05 * truth.sum()  # grown onto its surroundings
    assert not (args[2] & (image[2] == scene.panda.body)).any()
    assert counts["target_points"] != ideal["target_points"]


def test_a_small_clutter_scene_through_the_service(grpc_server, tmp_path, monkeypatch):
    """Three objects picked through a real server; the report's claims checked against what was
    sent and what the simulation showed at the end of each try."""
    sent = []
    grasps = GraspClient.grasps

    def spy(self, points, T_base_camera=None, **options):
        sent.append((np.asarray(points, np.float32), options["scene_points"].astype(np.float32)))
        return grasps(self, points, T_base_camera, **options)

    monkeypatch.setattr(GraspClient, "grasps", spy)
    taken = []  # (object id, why, lowest z, fingers touching) as rest() takes them
    rest = ClutterScene.rest

    def rest_spy(self, take):
        for i, why in take.items():
            taken.append((self.specs[i].object_id, why, self.lowest_z(i), self.fingers_touching(i)))
        return rest(self, take)

    monkeypatch.setattr(ClutterScene, "rest", rest_spy)
    cfg = replace(THREE, out=str(tmp_path))
    report = run_clutter(cfg, grpc_server.url)

    (scene,) = report["scenes"]
    n, tries, objects = scene["n_objects"], scene["tries"], scene["objects"]
    assert n == 3 and len(objects) == 3 and report["n_objects"] == 3
    assert scene["executions"] == sum(t["executed"] for t in tries) <= 2 * n
    assert report["config"]["num_grasps"] == 100  # the shipped model knows the table
    # what was sent: the target's pixels, and a scene without them
    assert len(sent) == len(tries)
    for (points, scene_points), t in zip(sent, tries, strict=True):
        assert len(points) == t["target_points"] >= MIN_VISIBLE_PIXELS
        assert len(scene_points) == t["scene_points"] > 0
        assert not set(map(tuple, scene_points)) & set(map(tuple, points))
    assert len({t["request_seed"] for t in tries}) == len(tries)
    # every try's cause is one of the classes; only executed tries moved the arm
    for t in tries:
        assert t["outcome"] == "success" or t["outcome"] in CAUSES
        assert t["success"] == (t["outcome"] == "success")
        if not t["executed"]:
            assert t["outcome"] in ("no_grasp", "no_ik", "arm_collision")
            assert t["executed_rank"] is None and not t["disturbed"]
        else:
            assert 1 <= t["executed_rank"] <= t["returned"]
        assert t["attempts"] == len(t["looked_at"]) <= t["returned"]
    # a picked object was really held above the table at the end of its try, and taken away
    picked = [o["object_id"] for o in objects if o["status"] == "picked"]
    along = [o["object_id"] for o in objects if o["status"] == "lifted_along"]
    assert sorted(picked) == sorted(t["object_id"] for t in tries if t["success"])
    assert sorted(i for i, why, *_ in taken if why == "picked") == sorted(picked)
    assert sorted(i for i, why, *_ in taken if why == "lifted_along") == sorted(along)
    for object_id, why, lowest, touching in taken:
        if why == "picked":
            assert lowest - TABLE_TOP_Z > HELD_MIN_HEIGHT and touching >= 1, object_id
    # objects: tries add up, statuses partition them, the rates follow
    for o in objects:
        mine = [t for t in tries if t["object_id"] == o["object_id"]]
        assert o["tries"] == len(mine) <= cfg.tries
        assert o["outcomes"] == [t["outcome"] for t in mine]
        assert (o["picked_on_try"] is not None) == (o["status"] == "picked")
        if o["status"] == "picked":  # picked on its last try, and never tried after
            assert o["outcomes"][-1] == "success" and o["picked_on_try"] == o["tries"]
    statuses = report["objects_by_status"]
    assert sum(statuses.values()) == n and statuses["picked"] == len(picked)
    assert scene["cleared"] == len(picked) + len(along) == report["cleared"]
    assert report["clearance_rate"] == scene["cleared"] / n
    successes = sum(t["success"] for t in tries)
    assert report["success_per_execution"] == (
        successes / scene["executions"] if scene["executions"] else 0.0
    )
    assert sum(report["failures"].values()) == len(tries) - successes
    left = n - scene["cleared"] - scene["lost"]
    assert scene["left"] == left == len(scene["left_on_table"])
    assert (scene["stop"] == "clear") == (left == 0)
    if scene["stop"] == "no_target":  # every object left had its tries (all are in view)
        assert all(o["tries"] == cfg.tries for o in objects if o["status"] == "left")
    if scene["stop"] == "executions":
        assert scene["executions"] == 2 * n


def test_gdn_pick_clutter_command_over_grpc_with_depth(grpc_server, tmp_path):
    out = tmp_path / "clutter.json"
    result = subprocess.run(
        [sys.executable, "-m", "gdn_cli.main", "pick", "--clutter", "--url", grpc_server.grpc_url,
         "--input", "depth", "--scenes", "1", "--objects-min", "3", "--objects-max", "3",
         "--out", str(tmp_path), "--json", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert "clearance rate" in result.stdout and "success per execution" in result.stdout
    assert "failures by cause" in result.stdout
    saved = json.loads(out.read_text())
    assert saved["config"]["input"] == "depth" and saved["url"].startswith("grpc://")
    (scene,) = saved["scenes"]
    assert scene["seed"] == 0 and scene["n_objects"] == 3
    assert all(t["input"] == "depth" and t["target_points"] > 0 for t in scene["tries"])
    for o in scene["objects"]:
        assert o["object_id"] in result.stdout
    assert {"clearance_rate", "success_per_execution", "failures", "objects_by_status"} <= set(
        saved
    )
