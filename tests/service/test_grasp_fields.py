"""What a robot needs from each grasp: the opening from the cloud between the fingers, the
approach, the grasp centre and the first contacts; and the request's approach cone, workspace box
and min_grasps (more sampling rounds, a reason when too few survive). The shipped model, in
process."""

from __future__ import annotations

import numpy as np
import pytest

from gdn_core import gripper
from gdn_core.frames import invert_rigid, transform_points
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError


@pytest.fixture(scope="module")
def pipeline():
    return GraspPipeline(ServiceSettings())


def _run(pipeline, view, **options):
    points, T = view
    request = GraspRequest(points=points.tolist(), camera_pose=T.tolist(), seed=2, **options)
    return pipeline.run(request)


@pytest.fixture(scope="module")
def box_view(mug_view):
    """A 5 × 3 × 8 cm box standing where the mug stands (its visible and hidden faces), in the
    mug view's camera frame; and (the box in the base frame)."""
    _, T = mug_view
    rng = np.random.default_rng(0)
    centre = transform_points(T, mug_view[0]).mean(axis=0)
    half = np.array([0.025, 0.015, 0.04])
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            f = rng.uniform(-half, half, size=(400, 3))
            f[:, axis] = sign * half[axis]
            faces.append(f)
    base = np.concatenate(faces) + centre
    return transform_points(invert_rigid(T), base), T, base


def test_each_grasp_carries_its_width_approach_centre_and_contacts(pipeline, box_view):
    points, T, base = box_view
    response = _run(pipeline, (points, T), num_grasps=60, top_k=20)
    assert response.grasps
    with_contacts = 0
    for g in response.grasps:
        pose = np.asarray(g.pose)
        np.testing.assert_allclose(g.approach, pose[:3, 2])
        assert abs(np.linalg.norm(g.approach) - 1.0) < 1e-9
        np.testing.assert_allclose(
            g.grasp_centre, pose[:3, 3] + gripper.GRASP_CENTRE_Z * pose[:3, 2]
        )
        hand = transform_points(invert_rigid(pose), base)
        inside = gripper.closing_region_contains(hand)
        if not inside.any():
            assert g.width == gripper.OPEN_WIDTH and g.contact_points is None
            continue
        with_contacts += 1
        extent = np.ptp(hand[inside, 1])
        assert extent <= g.width <= gripper.OPEN_WIDTH
        left, right = (np.asarray(p) for p in g.contact_points)
        # observed points: the ones of largest and smallest y between the fingers
        in_base = base[inside]
        np.testing.assert_allclose(left, in_base[np.argmax(hand[inside, 1])], atol=1e-9)
        np.testing.assert_allclose(right, in_base[np.argmin(hand[inside, 1])], atol=1e-9)
    assert with_contacts > 0
    # the box is 3 or 5 cm across: a grasp across it closes to less than the open width
    assert min(g.width for g in response.grasps) < gripper.OPEN_WIDTH


def test_the_approach_cone_rejects_and_counts_the_grasps_outside(pipeline, mug_view):
    free = _run(pipeline, mug_view, num_grasps=40, top_k=40)
    direction = np.asarray(free.grasps[0].approach)
    cos = np.array([np.dot(g.approach, direction) for g in free.grasps])
    limit = 40.0
    inside = cos >= np.cos(np.radians(limit))
    cone = {"direction": (2.0 * direction).tolist(), "max_angle_deg": limit}  # any length
    constrained = _run(pipeline, mug_view, num_grasps=40, top_k=40, approach_constraint=cone)
    assert 0 < inside.sum() < len(inside)
    assert constrained.counts.rejected_approach == int((~inside).sum())
    kept = [g.pose for g, ok in zip(free.grasps, inside, strict=True) if ok]
    assert [g.pose for g in constrained.grasps] == kept


def test_the_workspace_rejects_and_counts_grasp_centres_outside(pipeline, mug_view):
    free = _run(pipeline, mug_view, num_grasps=40, top_k=40)
    centres = np.array([g.grasp_centre for g in free.grasps])
    low = np.median(centres, axis=0) - [1.0, 1.0, 0.0]  # the upper half of the centres in z
    high = centres.max(axis=0) + 1.0
    inside = np.all((centres >= low) & (centres <= high), axis=1)
    box = {"min": low.tolist(), "max": high.tolist()}
    constrained = _run(pipeline, mug_view, num_grasps=40, top_k=40, workspace=box)
    assert 0 < inside.sum() < len(inside)
    assert constrained.counts.rejected_workspace == int((~inside).sum())
    assert constrained.counts.rejected_approach == 0
    assert len(constrained.grasps) == inside.sum()


def test_min_grasps_samples_again_until_enough_survive(pipeline, mug_view):
    free = _run(pipeline, mug_view, num_grasps=20, top_k=20)
    cone = {"direction": free.grasps[0].approach, "max_angle_deg": 15.0}
    once = _run(pipeline, mug_view, num_grasps=20, top_k=20, approach_constraint=cone)
    assert once.counts.rounds == 1 and 0 < once.counts.returned < 20
    wanted = once.counts.returned + 1
    more = _run(
        pipeline, mug_view, num_grasps=20, top_k=20, approach_constraint=cone, min_grasps=wanted
    )
    assert more.counts.rounds > 1 and more.counts.sampled == 20 * more.counts.rounds
    assert more.counts.returned >= wanted or more.counts.rounds == 3
    assert (more.reason is None) == (more.counts.returned >= wanted)
    # the first round is the one-round request's: its grasps are all among the answer
    first = {tuple(map(tuple, g.pose)) for g in once.grasps}
    assert first <= {tuple(map(tuple, g.pose)) for g in more.grasps}


def test_no_grasp_left_gives_a_reason_after_the_bounded_rounds(pipeline, mug_view):
    far = {"min": [50.0, 50.0, 50.0], "max": [51.0, 51.0, 51.0]}
    response = _run(pipeline, mug_view, num_grasps=10, top_k=5, workspace=far, min_grasps=1)
    assert response.grasps == [] and response.counts.rounds == ServiceSettings().max_sample_rounds
    assert response.counts.sampled == 10 * response.counts.rounds
    assert response.reason.startswith("no grasp survived: of 30 sampled in 3 rounds")
    assert "had their grasp centre outside the workspace" in response.reason
    assert _run(pipeline, mug_view, num_grasps=10).reason is None


@pytest.mark.parametrize(
    ("options", "field", "reason"),
    [({"min_grasps": 11, "top_k": 10}, "min_grasps", "exceeds top_k"),
     ({"approach_constraint": {"direction": [0, 0], "max_angle_deg": 10}},
      "approach_constraint.direction", "[x, y, z]"),
     ({"approach_constraint": {"direction": [0, 0, 0], "max_angle_deg": 10}},
      "approach_constraint.direction", "zero vector"),
     ({"workspace": {"min": [0, 0, 1], "max": [1, 1, 0]}}, "workspace.max", "below"),
     ({"workspace": {"min": [0, 0], "max": [1, 1, 1]}}, "workspace.min", "[x, y, z]")],
)  # fmt: skip
def test_bad_constraints_are_refused_naming_the_field(pipeline, mug_view, options, field, reason):
    points, T = mug_view
    with pytest.raises(InputError) as refused:
        pipeline.check(GraspRequest(points=points.tolist(), camera_pose=T.tolist(), **options))
    assert refused.value.field == field and reason in refused.value.reason
