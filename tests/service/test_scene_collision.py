"""Scene-aware collision: scene points (the other objects, the table) reject the grasps that hit
them, counted apart (counts.rejected_scene), without moving anything else; table.estimate fits the
scene; bad scene points are 422s naming the field; no scene points, no change (test_golden).
The shipped model and the committed mug view, in process."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from gdn_core import gripper, guidance
from gdn_core.frames import invert_rigid, transform_points
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError


@pytest.fixture(scope="module")
def pipeline():
    return GraspPipeline(ServiceSettings())


def _cube(centre: np.ndarray, size: float, per_side: int = 10) -> np.ndarray:
    """Points on the faces of a cube, centre (3,)."""
    g = np.linspace(-size / 2, size / 2, per_side)
    u, v = [a.ravel() for a in np.meshgrid(g, g)]
    faces = []
    for axis in range(3):
        for side in (-size / 2, size / 2):
            p = np.zeros((len(u), 3))
            p[:, axis], p[:, (axis + 1) % 3], p[:, (axis + 2) % 3] = side, u, v
            faces.append(p)
    return np.concatenate(faces) + centre


def _run(pipeline, view, **options):
    points, T = view
    request = GraspRequest(
        points=points.tolist(), camera_pose=T.tolist(), num_grasps=60, top_k=60, seed=9,
        guidance={"enabled": False}, ranking="heuristic", **options,
    )  # fmt: skip
    return pipeline.run(request)


def test_a_grasp_clear_of_the_object_but_hitting_a_scene_box_is_rejected(pipeline, mug_view):
    points, T_base_camera = mug_view
    plain = _run(pipeline, mug_view)
    poses = np.array([g.pose for g in plain.grasps])
    assert len(poses) > 3
    # a 2 cm box of scene points about the finger sphere of the best grasp farthest from the mug
    # (and above the table's band): the grasp passes the object-only filter, and hits the box
    points_base = transform_points(T_base_camera, points)
    centres = gripper.sphere_centres(poses[:1], gripper.OPEN_WIDTH)[0]
    gap = np.linalg.norm(centres[:, None] - points_base[None], axis=2).min(axis=1)
    high = centres[:, 2] > points_base[:, 2].min() + 0.03
    box = _cube(centres[np.argmax(np.where(high, gap, -1.0))], 0.02)
    assert np.linalg.norm(box[:, None] - points_base[None], axis=2).min() > 0.002
    assert guidance.in_collision(poses[:1], box, 0.0)[0]
    hit = guidance.in_collision(poses, box, 0.0)
    scene_camera = transform_points(invert_rigid(T_base_camera), box)

    with_scene = _run(pipeline, mug_view, scene_points=scene_camera.tolist())
    c, c0 = with_scene.counts, plain.counts
    assert c.rejected_scene == int(hit.sum()) >= 1 and c0.rejected_scene == 0
    # the object-only verdicts are unchanged: the same grasps were sampled and filtered
    assert (c.sampled, c.rejected_table, c.rejected_collision) == (
        c0.sampled, c0.rejected_table, c0.rejected_collision,
    )  # fmt: skip
    np.testing.assert_array_equal(np.array([g.pose for g in with_scene.grasps]), poses[~hit])
    # packed float32 (float32-exact points) says the same
    raw = np.ascontiguousarray(scene_camera, dtype="<f4")
    packed = _run(
        pipeline, mug_view, scene_points_b64=base64.b64encode(raw.tobytes()).decode("ascii")
    )
    assert packed.counts.rejected_scene == c.rejected_scene


def test_scene_points_on_the_table_are_left_to_the_table_filter(pipeline, mug_view):
    """A scene of table points alone (within the band above the plane) rejects nothing."""
    points, T_base_camera = mug_view
    z = transform_points(T_base_camera, points)[:, 2].min()
    g = np.linspace(-0.3, 0.3, 60)
    x, y = [a.ravel() for a in np.meshgrid(g + 0.5, g)]
    table = np.column_stack([x, y, np.full_like(x, z + 0.004)])
    plain = _run(pipeline, mug_view)
    on_table = _run(
        pipeline,
        mug_view,
        scene_points=transform_points(invert_rigid(T_base_camera), table).tolist(),
    )
    assert on_table.counts.rejected_scene == 0
    assert [g.pose for g in on_table.grasps] == [g.pose for g in plain.grasps]


def test_guidance_with_a_scene_moves_grasps_off_it(pipeline, mug_view):
    """A 6 cm box beside the mug: of the grasps guided without the scene, some 20 % hit it;
    guided with it, (almost) none is left to reject."""
    points, T_base_camera = mug_view
    centre = transform_points(T_base_camera, points).mean(axis=0)
    box = _cube(centre + np.array([0.0, 0.07, 0.0]), 0.06)
    scene = transform_points(invert_rigid(T_base_camera), box).tolist()
    request = dict(points=points.tolist(), camera_pose=T_base_camera.tolist(), num_grasps=100,
                   top_k=100, seed=2)  # fmt: skip
    guided = pipeline.run(GraspRequest(**request, scene_points=scene))
    plain = pipeline.run(GraspRequest(**request))
    unguided_hits = int(guidance.in_collision(np.array([g.pose for g in plain.grasps]), box).sum())
    assert unguided_hits >= 10
    assert guided.counts.rejected_scene <= unguided_hits // 5
    assert guided.counts.returned >= plain.counts.returned - 5
    poses = np.array([g.pose for g in guided.grasps])
    assert not guidance.in_collision(poses, box, 0.0).any()


def test_table_estimate_fits_the_scene_points(pipeline, mug_view):
    points, T_base_camera = mug_view
    rng = np.random.default_rng(0)
    # a table tilted 4° about x, 2 mm of noise, and a box standing on it
    tilt = np.radians(4.0)
    normal = np.array([0.0, -np.sin(tilt), np.cos(tilt)])
    offset = transform_points(T_base_camera, points)[:, 2].min() - 0.002
    e1, e2 = np.array([1.0, 0.0, 0.0]), np.cross(normal, [1.0, 0.0, 0.0])
    foot = np.array([0.5, 0.0, 0.0])
    foot += (offset - foot @ normal) * normal  # on the plane, under the mug
    uv = rng.uniform(-0.3, 0.3, (4000, 2))
    noise = rng.normal(0.0, 0.001, (len(uv), 1))
    plane = foot + uv[:, :1] * e1 + uv[:, 1:] * e2 + noise * normal
    scene = np.concatenate([plane, _cube(np.array([0.5, 0.15, offset + 0.05]), 0.08)])
    request = GraspRequest(
        points=points.tolist(), camera_pose=T_base_camera.tolist(), table={"estimate": True},
        scene_points=transform_points(invert_rigid(T_base_camera), scene).tolist(), seed=1,
    )  # fmt: skip
    fitted = pipeline.check(request).table_plane
    assert np.degrees(np.arccos(np.clip(fitted.normal @ normal, -1, 1))) < 0.5
    assert abs(fitted.offset - offset) < 0.002


def _refused(pipeline, mug_view, **fields) -> InputError:
    points, T = mug_view
    with pytest.raises(InputError) as refused:
        pipeline.check(GraspRequest(points=points.tolist(), camera_pose=T.tolist(), **fields))
    return refused.value


@pytest.mark.parametrize(
    ("fields", "field", "words"),
    [
        ({"scene_points": [[0.0, 0.0, float("nan")]]}, "scene_points", "NaN or infinite"),
        ({"scene_points": [[0.0, 0.0]]}, "scene_points", "every point must be [x, y, z]"),
        ({"scene_points": []}, "scene_points", "no points"),
        ({"scene_points": [[0.0, 0.0, 500.0]]}, "scene_points", "beyond ±100 m"),
        ({"scene_points_b64": "AAAA"}, "scene_points_b64", "whole number of float32"),
        ({"scene_points_b64": "A"}, "scene_points_b64", "not a multiple of 4"),
        ({"scene_points": [[0.0, 0.0, 1.0]], "scene_points_b64": "AAAAAAAAAAAAAAAA"},
         "scene_points", "send one of"),
        ({"scene_points": [[0.0, 0.0, 1.0]] * 5, "table": {"estimate": True}},
         "scene_points", "a table plane needs at least 30"),
    ],
)  # fmt: skip
def test_bad_scene_points_are_422s_naming_the_field(pipeline, mug_view, fields, field, words):
    got = _refused(pipeline, mug_view, **fields)
    assert got.field == field and words in got.reason, str(got)


def test_more_scene_points_than_the_limit_are_refused(mug_view):
    small = GraspPipeline(ServiceSettings(max_scene_points=10))
    got = _refused(small, mug_view, scene_points=[[0.0, 0.0, 1.0]] * 11)
    assert got.field == "scene_points" and "more than the maximum 10 scene points" in got.reason
    assert small.check(
        GraspRequest(points=mug_view[0].tolist(), scene_points=[[0.0, 0.0, 1.0]] * 10)
    ).scene_camera.shape == (10, 3)


def test_a_scene_of_only_a_line_with_estimate_names_the_scene(pipeline, mug_view):
    line = [[0.01 * k, 0.0, 1.0] for k in range(40)]
    got = _refused(pipeline, mug_view, scene_points=line, table={"estimate": True})
    assert got.field == "scene_points" and "no table plane" in got.reason
