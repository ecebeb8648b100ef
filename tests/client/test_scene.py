"""The pick scene: the object comes to rest on the table within reach, deterministically."""

from __future__ import annotations

import numpy as np
import pytest

from gdn_client.scene import TABLE_TOP_Z, PickScene


@pytest.mark.parametrize("name", ["bottle_scene", "mug_scene"])
def test_object_rests_on_the_table_within_reach(request, name):
    import pybullet as p

    scene = request.getfixturevalue(name)
    scene.reset()
    lowest = scene.object_points_base()[:, 2].min()
    # Bullet's contact margin keeps resting convex shapes ~1 mm above the surface.
    assert TABLE_TOP_Z - 0.001 < lowest < TABLE_TOP_Z + 0.003
    linear, angular = p.getBaseVelocity(scene.object, physicsClientId=scene.client)
    assert np.linalg.norm(linear) < 0.005 and np.linalg.norm(angular) < 0.05
    x, y = scene.T_base_object()[:2, 3]
    assert 0.5 <= x <= 0.6 and -0.1 <= y <= 0.1
    # Upright keeps the bottle's +z up; the mug's drop draws a face and a tilt, then settles.
    if name == "bottle_scene":
        assert scene.T_base_object()[2, 2] > 0.999


def test_scene_is_deterministic_and_seed_dependent(mug_scene, mug_spec, small_camera):
    mug_scene.reset()
    with PickScene(mug_spec, seed=3, camera=small_camera) as again:
        np.testing.assert_array_equal(again.T_base_object(), mug_scene.T_base_object())
    with PickScene(mug_spec, seed=4, camera=small_camera) as other:
        assert np.abs(other.T_base_object() - mug_scene.T_base_object()).max() > 0.01


def test_a_closed_scene_says_so(bottle_spec):
    scene = PickScene(bottle_spec, seed=0)
    with pytest.raises(RuntimeError, match="context manager"):
        scene.panda  # noqa: B018
