"""gdn_service.validate.check_request, in-process: each cross-field refusal names its field and
says why, the limit itself is still allowed (the comparisons are strict where the settings say
"maximum"), and a valid request comes back as the camera-frame points and T_base_camera.

No model is loaded: check_request takes the model's step count and kind as arguments.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
import pytest

from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import CheckedRequest, InputError, check_request, points_to_b64

MODEL_STEPS = 100  # the served model's N (the shipped model's, not that it matters here)
# explicit limits, so a GDN_* variable in the environment cannot move them
SETTINGS = ServiceSettings(max_grasps=50, max_coordinate=2.0)


def _cloud(n: int = 128) -> np.ndarray:
    """A curved 6 cm patch 0.6 m in front of the camera, exactly representable in float32."""
    rng = np.random.default_rng(0)
    face = rng.uniform(-0.03, 0.03, (n, 2))
    cloud = np.column_stack([face, 0.6 + 2.0 * face[:, 0] ** 2])
    return cloud.astype(np.float32).astype(np.float64)


CLOUD = _cloud()
B64 = base64.b64encode(CLOUD.astype("<f4").tobytes()).decode()


def _pose() -> np.ndarray:
    """A rigid T_base_camera: a turn of 0.5 rad about (1, 1, 1)/√3 and a shift."""
    axis, angle = np.ones(3) / np.sqrt(3.0), 0.5
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = [0.4, -0.1, 0.7]
    return T


def _request(**fields: Any) -> GraspRequest:
    """A valid request (the JSON cloud) with `fields` replacing or adding to it."""
    body: dict[str, Any] = {"points": CLOUD.tolist(), "num_grasps": 20, "top_k": 5, **fields}
    return GraspRequest.model_validate({k: v for k, v in body.items() if v is not None})


def _check(
    request: GraspRequest, steps: int | None = MODEL_STEPS, kind: str = "gdn"
) -> CheckedRequest:
    return check_request(request, SETTINGS, steps, kind)


def _refused(
    request: GraspRequest, steps: int | None = MODEL_STEPS, kind: str = "gdn"
) -> InputError:
    with pytest.raises(InputError) as info:
        _check(request, steps, kind)
    return info.value


# ---------------------------------------------------------------- a valid request


def test_a_valid_request_gives_its_camera_points_and_pose():
    T = _pose()
    checked = _check(_request(camera_pose=T.tolist()))
    assert checked.points_camera.dtype == np.float64
    np.testing.assert_array_equal(checked.points_camera, CLOUD)
    np.testing.assert_array_equal(checked.T_base_camera, T)
    assert checked.request.num_grasps == 20


def test_no_camera_pose_means_the_points_are_in_the_base_frame():
    np.testing.assert_array_equal(_check(_request()).T_base_camera, np.eye(4))


def test_points_b64_decodes_to_the_same_cloud_as_points():
    checked = _check(_request(points=None, points_b64=B64))
    np.testing.assert_array_equal(checked.points_camera, CLOUD)


def test_points_to_b64_writes_the_format_the_service_reads():
    assert points_to_b64(CLOUD) == B64  # float32 little-endian triples, base64
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        points_to_b64(CLOUD[:, :2])


# ---------------------------------------------------------------- one cloud


@pytest.mark.parametrize("fields", [{"points_b64": B64}, {"points": None}], ids=["both", "neither"])
def test_exactly_one_of_points_and_points_b64(fields):
    error = _refused(_request(**fields))
    assert (error.field, error.reason) == (
        "points",
        "send exactly one of points, points_b64 and depth",
    )
    assert str(error) == "points: send exactly one of points, points_b64 and depth"


# ---------------------------------------------------------------- counts


def test_top_k_may_not_exceed_num_grasps():
    error = _refused(_request(num_grasps=10, top_k=11))
    assert error.field == "top_k"
    assert error.reason == "11 exceeds num_grasps (10)"
    _check(_request(num_grasps=10, top_k=10))  # equal is fine


def test_num_grasps_may_not_exceed_the_services_maximum():
    error = _refused(_request(num_grasps=SETTINGS.max_grasps + 1))
    assert error.field == "num_grasps"
    assert error.reason == f"{SETTINGS.max_grasps + 1} exceeds the maximum {SETTINGS.max_grasps}"
    _check(_request(num_grasps=SETTINGS.max_grasps))


# ---------------------------------------------------------------- the table


@pytest.mark.parametrize("height", [2.5, -2.5])
def test_a_table_beyond_max_coordinate_is_refused(height):
    error = _refused(_request(table={"height": height}))
    assert error.field == "table.height"
    assert error.reason == f"{height:g} m is beyond ±2 m"


@pytest.mark.parametrize("height", [2.0, -2.0, 0.0])
def test_a_table_within_max_coordinate_is_served(height):
    assert _check(_request(table={"height": height})).request.table.height == height


# ---------------------------------------------------------------- the sampler's steps


@pytest.mark.parametrize("steps", [MODEL_STEPS - 1, MODEL_STEPS + 1, 10])
def test_ddpm_runs_exactly_the_models_steps(steps):
    error = _refused(_request(sampler={"method": "ddpm", "steps": steps}))
    assert error.field == "sampler.steps"
    assert error.reason == f"DDPM runs the model's {MODEL_STEPS} steps; got {steps} (use ddim)"


@pytest.mark.parametrize("steps", [None, MODEL_STEPS])
def test_ddpm_with_the_models_steps_or_none_is_served(steps):
    _check(_request(sampler={"method": "ddpm", "steps": steps}))


def test_ddim_may_not_take_more_steps_than_the_model_has():
    error = _refused(_request(sampler={"method": "ddim", "steps": MODEL_STEPS + 1}))
    assert error.field == "sampler.steps"
    assert error.reason == f"{MODEL_STEPS + 1} exceeds the model's {MODEL_STEPS} steps"
    _check(_request(sampler={"method": "ddim", "steps": MODEL_STEPS}))
    _check(_request(sampler={"method": "ddim", "steps": 1}))


def test_a_model_without_steps_checks_no_step_count():
    """A CVAE has no diffusion (num_diffusion_steps None): DDIM's steps are not compared."""
    request = _request(sampler={"steps": 500}, guidance={"enabled": False})
    assert _check(request, steps=None, kind="cvae").request.sampler.steps == 500


# ---------------------------------------------------------------- the sampler and the model kind


@pytest.mark.parametrize("kind", ["euclidean", "cvae"])
def test_guidance_needs_a_gdn_model(kind):
    error = _refused(_request(), kind=kind)  # guidance is on by default
    assert error.field == "guidance.enabled"
    assert error.reason == (
        f"collision guidance needs a GDN model; this service runs a {kind} model"
    )
    _check(_request(guidance={"enabled": False}), kind=kind)


def test_guidance_on_a_gdn_model_is_served():
    assert _check(_request(guidance={"enabled": True})).request.guidance.enabled


def test_eta_on_euclidean_ddim_is_refused():
    request = _request(sampler={"eta": 0.5}, guidance={"enabled": False})
    error = _refused(request, kind="euclidean")
    assert error.field == "sampler.eta"
    assert error.reason == "GDN-Euclidean samples DDIM deterministically: use 0"


@pytest.mark.parametrize(
    "sampler",
    [{"eta": 0.0}, {}, {"method": "ddpm", "eta": 0.5}],
    ids=["eta=0", "eta unset", "ddpm ignores eta"],
)
def test_euclidean_without_ddim_noise_is_served(sampler):
    _check(_request(sampler=sampler, guidance={"enabled": False}), kind="euclidean")


def test_eta_on_gdn_ddim_is_served():
    _check(_request(sampler={"eta": 0.5}))
