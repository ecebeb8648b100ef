import numpy as np
import pytest
import trimesh

from gdn_core import frames, gripper
from gdn_core.gripper_fit import panda_gripper_parts
from gdn_data.candidates import (
    CandidateParams,
    GripperPenetrationTest,
    grasps_from_contacts,
    sample_antipodal_candidates,
)


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box(extents=(0.04, 0.06, 0.10))


def _max_depth_in_gripper(mesh, T, n=60000):
    """Naive reference: the deepest dense mesh sample inside any convex gripper part (m)."""
    pts = np.concatenate([mesh.sample(n), mesh.vertices])
    hulls = [p.convex_hull for p in panda_gripper_parts(gripper.OPEN_WIDTH)]
    ph = frames.transform_points(frames.invert_rigid(T), pts)
    depth = -np.inf
    for h in hulls:
        offsets = np.sum(h.face_normals * h.triangles[:, 0], axis=1)
        depth = max(depth, np.min(offsets[None] - ph @ h.face_normals.T, axis=1).max())
    return depth


@pytest.mark.slow  # candidate generation (~3 s)
def test_candidates_are_antipodal_within_the_opening_and_clear_of_the_box(box):
    params = CandidateParams(num_candidates=60)
    T = sample_antipodal_candidates(box, np.random.default_rng(0), params)
    assert len(T) == 60
    assert np.all(frames.rigidity_error(t)[0] < 1e-9 for t in T)
    for t in T[:15]:
        # the fingers' closing line (hand y through the grasp centre) crosses the box between
        # two faces the fingers can reach: a box's antipodal pairs are opposite faces
        widths = []
        for depth in params.depths:
            z = gripper.GRASP_CENTRE_Z - depth
            centre = frames.transform_points(t, np.array([[0.0, 0.0, z]]))[0]
            y_axis = t[:3, 1]
            locs, _, _ = box.ray.intersects_location(
                [centre - 0.2 * y_axis, centre + 0.2 * y_axis],
                [y_axis, -y_axis],
                multiple_hits=False,
            )
            widths.append(np.linalg.norm(locs[0] - locs[1]) if len(locs) == 2 else np.inf)
        assert min(widths) < params.max_width + 1e-9
        # and the open gripper keeps clear of the box (dense naive check)
        assert _max_depth_in_gripper(box, t) < 0.0


def test_penetration_test_flags_a_buried_hand_and_passes_a_clear_one(box):
    test = GripperPenetrationTest(box, CandidateParams(), np.random.default_rng(0))
    # a top-down grasp across the 4 cm side, the grasp centre 2 cm below the top face: clear
    clear = np.eye(4)  # approach −z (down), fingers along x (the 4 cm side)
    clear[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    clear[:3, 3] = [0.0, 0.0, 0.05 - 0.02 + gripper.GRASP_CENTRE_Z]
    # the same hand 6 cm lower: the palm is inside the box
    buried = clear.copy()
    buried[2, 3] -= 0.06
    hits = test(np.stack([clear, buried]))
    assert hits.tolist() == [False, True]
    assert _max_depth_in_gripper(box, clear) < 0 < _max_depth_in_gripper(box, buried)


def test_grasps_from_contacts_put_the_contact_midpoint_at_the_grasp_centre():
    rng = np.random.default_rng(3)
    p1 = rng.normal(size=(10, 3))
    p2 = p1 + 0.03 * rng.normal(size=(10, 3))
    T = grasps_from_contacts(p1, p2, (0.0, 0.01), rng)
    mid = 0.5 * (p1 + p2)
    for k, depth in enumerate((0.0, 0.01)):
        for j in range(10):
            t = T[10 * k + j]
            local = frames.transform_points(frames.invert_rigid(t), mid[j : j + 1])[0]
            np.testing.assert_allclose(local, [0, 0, gripper.GRASP_CENTRE_Z - depth], atol=1e-12)
            d = (p2[j] - p1[j]) / np.linalg.norm(p2[j] - p1[j])
            np.testing.assert_allclose(t[:3, 1], d, atol=1e-12)
