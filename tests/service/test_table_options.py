"""The request's table: one way of giving it (height, plane or points to fit), 4xx reasons that
name the field, the fitted plane where the points say, and the guidance that keeps grasps off it.
Served by the shipped model (models/gdn-default), in process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gdn_core.frames import invert_rigid, transform_points
from gdn_core.table import TablePlane, clears_plane
from gdn_service.pipeline import GraspPipeline, sampler_settings
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_pipeline.npz"


@pytest.fixture(scope="module")
def view():
    with np.load(GOLDEN) as z:
        return z["points_camera"].astype(np.float64), z["T_base_camera"]


@pytest.fixture(scope="module")
def pipeline():
    return GraspPipeline(ServiceSettings())


def _table_points_camera(T_base_camera: np.ndarray, height: float, n: int = 600) -> np.ndarray:
    """Points of the plane z = height (base frame) around the object, in the camera frame."""
    rng = np.random.default_rng(0)
    base = np.c_[rng.uniform(-0.25, 0.25, size=(n, 2)), np.full(n, height)]
    base[:, 2] += rng.normal(scale=0.001, size=n)  # a depth sensor's noise
    return transform_points(invert_rigid(T_base_camera), base)


def _request(view, **table) -> GraspRequest:
    points, T = view
    return GraspRequest(
        points=points.tolist(), camera_pose=T.tolist(), num_grasps=30, seed=1, table=table
    )


@pytest.mark.parametrize(
    ("table", "field", "reason"),
    [
        ({"height": 0.0, "plane": {"normal": [0, 0, 1], "offset": 0.0}}, "table.plane", "one of"),
        ({"height": 0.0, "estimate": True}, "table.estimate", "one of"),
        ({"points": [[0.0, 0.0, 1.0]] * 40}, "table.points", "only with table.estimate"),
        ({"estimate": True}, "table.estimate", "needs table.points"),
        ({"plane": {"normal": [0, 0, 2], "offset": 0.0}}, "table.plane.normal", "unit vector"),
        ({"plane": {"normal": [0.0, 0.866, 0.5], "offset": 0.0}}, "table.plane.normal", "60°"),
        ({"plane": {"normal": [0, 1], "offset": 0.0}}, "table.plane.normal", "[x, y, z]"),
        ({"plane": {"normal": [0, 0, 1], "offset": 1e6}}, "table.plane.offset", "beyond"),
        ({"estimate": True, "points": [[0.0, 0.0, 1.0]] * 5}, "table.points", "minimum 30"),
    ],
)
def test_a_table_it_cannot_use_is_refused_naming_the_field(pipeline, view, table, field, reason):
    with pytest.raises(InputError) as refused:
        pipeline.check(_request(view, **table))
    assert refused.value.field == field and reason in refused.value.reason


def test_points_that_hold_no_plane_are_refused(pipeline, view):
    rng = np.random.default_rng(2)
    ball = rng.normal(size=(500, 3))
    ball = 0.1 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + [0.0, 0.0, 0.8]
    with pytest.raises(InputError) as refused:
        pipeline.check(_request(view, estimate=True, points=ball.tolist()))
    assert refused.value.field == "table.points" and "no table plane" in refused.value.reason


def test_the_table_is_fitted_to_its_points_and_the_grasps_keep_off_it(pipeline, view):
    points, T = view
    lowest = transform_points(T, points)[:, 2].min()
    table = _table_points_camera(T, lowest - 0.002)
    checked = pipeline.check(_request(view, estimate=True, points=table.tolist()))
    plane = checked.table_plane
    assert plane.normal[2] > np.cos(np.radians(1.0))
    assert plane.offset == pytest.approx(lowest - 0.002, abs=1e-3)
    response = pipeline.run(_request(view, estimate=True, points=table.tolist()))
    poses = np.array([g.pose for g in response.grasps])
    assert len(poses) and clears_plane(poses, plane, 0.001).all()


def test_a_plane_is_served_as_given(pipeline, view):
    normal = np.array([0.0, np.sin(np.radians(10.0)), np.cos(np.radians(10.0))])
    checked = pipeline.check(_request(view, plane={"normal": normal.tolist(), "offset": -0.05}))
    np.testing.assert_allclose(checked.table_plane.normal, normal, atol=1e-12)
    assert checked.table_plane.offset == -0.05
    assert pipeline.check(_request(view)).table_plane is None  # the cloud's lowest point


def test_guidance_pushes_grasps_off_the_table_instead_of_leaving_them_to_the_filter(pipeline, view):
    """With a table through the mug (7 cm above the cloud's lowest point, of its 9 cm) many
    unguided grasps reach into it and are filtered; with the table's cost in the guidance (the
    default) fewer. (At the mug's foot, and up to 5 cm above it, the shipped model, which sees
    the table, puts none into it either way.)
    The evaluator's guidance, which also sees the table, is off in both arms: the table's
    term is what is measured."""
    points, T = view
    height = transform_points(T, points)[:, 2].min() + 0.07
    rejected = {}
    for guide in (False, True):
        rejected[guide] = 0
        for seed in range(3):
            request = GraspRequest(
                points=points.tolist(),
                camera_pose=T.tolist(),
                num_grasps=100,
                seed=seed,
                table={"height": height, "guide": guide},
                guidance={"evaluator_steps": 0},
            )
            rejected[guide] += pipeline.run(request).counts.rejected_table
    assert rejected[False] > 0 and rejected[True] < rejected[False]


def test_the_guidance_keeps_the_filters_clearance(pipeline, view):
    """The table's term in the guidance uses the request's table.margin: grasps guided off a
    table through the mug clear the filter at a 2 cm margin too, none rejected."""
    points, T = view
    height = transform_points(T, points)[:, 2].min() + 0.05
    for seed in range(3):
        request = _request(view, height=height, margin=0.02).model_copy(
            update={"num_grasps": 100, "seed": seed}
        )
        response = pipeline.run(request)
        assert response.counts.rejected_table == 0
        poses = np.array([g.pose for g in response.grasps])
        assert clears_plane(poses, TablePlane.horizontal(height), 0.02).all()
    guided = sampler_settings(_request(view, margin=0.02), "gdn", False).guidance
    assert guided is not None and guided.step.table_margin == 0.02


def test_a_request_left_to_its_defaults_samples_with_the_services_defaults():
    """The request's defaults are `gdn_core.defaults`' (one definition, read by the schema and
    the sampler): the service's sampler and guidance, the table's term at the request's
    table.margin; table.guide off leaves the table out of the guidance."""
    from gdn_inference.sampling import service_guidance, service_sampler

    points = [[0.0, 0.0, 0.5]] * 64
    default = sampler_settings(GraspRequest(points=points), "gdn", False)
    assert default == service_sampler("gdn", guidance=service_guidance())
    assert (default.eta, default.temperature, default.num_inference_steps) == (1.0, 0.5, 10)
    assert (default.guidance.extra_steps, default.guidance.inner_steps) == (3, 2)
    margin = sampler_settings(GraspRequest(points=points, table={"margin": 0.02}), "gdn", False)
    assert margin.guidance == service_guidance(table_margin=0.02)
    unguided = sampler_settings(GraspRequest(points=points, table={"guide": False}), "gdn", False)
    assert unguided.guidance == service_guidance(table=False)
    # a model with an evaluator: its guidance too, at the defaults; evaluator_steps 0 turns it off
    with_evaluator = sampler_settings(GraspRequest(points=points), "gdn", True)
    assert with_evaluator == service_sampler("gdn", guidance=service_guidance(evaluator=True))
    assert with_evaluator.guidance.evaluator.calls == 1
    off = GraspRequest(points=points, guidance={"evaluator_steps": 0})
    assert sampler_settings(off, "gdn", True) == default
    three = GraspRequest(points=points, guidance={"evaluator_steps": 3})
    assert sampler_settings(three, "gdn", True).guidance.evaluator.calls == 3
