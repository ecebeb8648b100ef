"""API v1 request and response models: one source for the service, the SDK and openapi.yaml.

Frames: `points` are in the camera frame; `camera_pose` is `T_base_camera` (it maps camera-frame
points into the robot's base frame); returned poses are `T_base_hand` of the `panda_hand` link of
pybullet_data's `franka_panda/panda.urdf` (+z approach, fingers along ±y, grasp centre at
z = 0.105 m). Units: metres, radians unless a name says `_deg`.
"""

from __future__ import annotations

import math
import numbers
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema, WrapValidator

from gdn_core import defaults
from gdn_core.defaults import TABLE_MARGIN


def _whole_number(value: Any) -> Any:
    """5.0 is the integer 5 (in JSON Schema too) and NumPy's integers are integers; anything
    else (5.5, "5", true) is left for strict validation to refuse."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    return value


Int = Annotated[int, BeforeValidator(_whole_number)]


def _array(items: dict[str, Any], n: int) -> dict[str, Any]:
    return {"type": "array", "items": items, "minItems": n, "maxItems": n}


def _tuple(*items: dict[str, Any]) -> dict[str, Any]:
    return {
        "type": "array",
        "prefixItems": list(items),
        "minItems": len(items),
        "maxItems": len(items),
    }


_NUMBER = {"type": "number"}

# The shapes and limits are stated by the schema but checked by gdn_service.validate, whose
# errors say more than pydantic's would (the shape that came, which point is bad). The limits
# that are settings (point counts, the coordinate bound, max_grasps) are written into the schema
# by gdn_service.contract, from the served settings.
Matrix4 = Annotated[list[list[float]], WithJsonSchema(_array(_array(_NUMBER, 4), 4))]
# A rigid transform's last row is [0, 0, 0, 1]; that its rotation is orthonormal with det +1
# a JSON Schema cannot say (the field's description does).
Pose = Annotated[
    list[list[float]],
    WithJsonSchema(
        _tuple(
            *[_tuple(_NUMBER, _NUMBER, _NUMBER, {"type": "number"}) for _ in range(3)],
            {"const": [0, 0, 0, 1]},
        )
    ),
]


def _keep_parsed_cloud(value: Any, handler: Any) -> Any:
    """An (n, 3) float64 array is a cloud the service's own JSON reader produced
    (gdn_service.large_fields: strict rows of three numbers): kept as it is; anything else is
    validated as a list of lists of numbers."""
    parsed = isinstance(value, np.ndarray) and value.dtype == np.float64
    if parsed and value.ndim == 2 and value.shape[1] == 3:
        return value
    return handler(value)


Points = Annotated[
    list[list[float]],
    WrapValidator(_keep_parsed_cloud),
    WithJsonSchema({"type": "array", "items": _array(_NUMBER, 3)}),
]


def _keep_raw_bytes(value: Any, handler: Any) -> Any:
    """bytes are a gRPC message's packed field (the .proto carries the bytes themselves, where
    JSON carries their base64: gdn_service.grpc_convert), kept as they are; a str is validated
    as base64 text."""
    if isinstance(value, bytes):
        return value
    return handler(value)


# n float32 triples: 16 base64 characters each (12 bytes), never padded (the counts: contract)
PointsB64 = Annotated[
    str,
    WrapValidator(_keep_raw_bytes),
    WithJsonSchema({"type": "string", "pattern": "^(?:[A-Za-z0-9+/]{16})*$"}),
]
Vector3 = Annotated[list[float], WithJsonSchema(_array(_NUMBER, 3))]
# Canonical, padded base64 of at least one byte (an image, a PNG mask): its content is checked
# by the service (gdn_service.depth), its form here and in the schema.
Base64Bytes = Annotated[
    str,
    Field(min_length=4),
    WrapValidator(_keep_raw_bytes),
    WithJsonSchema(
        {
            "type": "string",
            "minLength": 4,
            "pattern": "^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{4}|[A-Za-z0-9+/]{2}==|"
            "[A-Za-z0-9+/]{3}=)$",
        }
    ),
]


def _given(name: str, schema: dict[str, Any]) -> dict[str, Any]:
    """JSON Schema: field `name` is there and not null (`schema` is its non-null type)."""
    return {"required": [name], "properties": {name: schema}}


def _not_both(*conditions: dict[str, Any]) -> dict[str, Any]:
    return {"allOf": list(conditions)}


_ARRAY, _STRING, _OBJECT, _TRUE = (
    {"type": "array"},
    {"type": "string"},
    {"type": "object"},
    {"const": True},
)


class _Strict(BaseModel):
    # An unknown (e.g. misspelt) field is an error, not silently ignored; and no value is
    # coerced: "5" or 5.5 is not an integer, "0.1" or true not a number, "yes" not a boolean.
    # (5.0 is an integer: see _whole_number.)
    model_config = ConfigDict(extra="forbid", strict=True)


class _Options(_Strict):
    # NaN and ±inf are errors of the option that holds them. (Points and camera_pose accept
    # them here and are checked by gdn_service.validate, which says where in the array.)
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class SamplerOptions(_Options):
    method: Literal["ddim", "ddpm"] = Field("ddim", description="DDIM (fast) or ancestral DDPM.")
    # (bounds before the validator, on the int: only there are they JSON Schema's)
    steps: Annotated[int, Field(ge=1, le=1000), BeforeValidator(_whole_number)] | None = Field(
        None,
        description=f"DDIM: denoising steps (default {defaults.DDIM_STEPS}). DDPM always runs the "
        "model's N steps; a value other than N is an error.",
    )
    temperature: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="Low-temperature α scaling the step covariance (DDPM, and DDIM when eta > 0). "
        f"null: {defaults.DDIM_TEMPERATURE:g} for DDIM, tuned on the validation objects "
        f"(MODEL.md); {defaults.DDPM_TEMPERATURE:g} for DDPM, the paper's.",
    )
    eta: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description="DDIM η: 0 deterministic, 1 each jump's DDPM posterior variance. null: "
        f"{defaults.DDIM_ETA:g} for GDN models (more successful grasps: MODEL.md), 0 for "
        "GDN-Euclidean, which samples DDIM deterministically only.",
    )


# The defaults of a request's guidance are the service's (`gdn_core.defaults`).
class GuidanceOptions(_Options):
    enabled: bool = Field(True, description="Collision-cost guidance against the cloud.")
    steps_at_zero: Int = Field(
        defaults.GUIDANCE_EXTRA_STEPS, ge=0, le=20, description="K extra denoising steps at i = 0."
    )
    inner_steps: Int = Field(
        defaults.GUIDANCE_INNER_STEPS,
        ge=1,
        le=20,
        description="M gradient steps per denoising step.",
    )
    max_translation: float = Field(
        defaults.GUIDANCE_MAX_TRANSLATION,
        gt=0.0,
        le=0.2,
        description="Largest translation of one guidance step (m).",
    )
    # ≥ 0.001°, not > 0: the guidance runs in radians, and a subnormal number of degrees
    # (5e-324) is 0 rad, which it cannot step with
    max_rotation_deg: float = Field(
        math.degrees(defaults.GUIDANCE_MAX_ROTATION),
        ge=1e-3,
        le=45.0,
        description="Largest rotation of one guidance step (degrees).",
    )
    margin: float = Field(
        defaults.GUIDANCE_MARGIN,
        ge=0.0,
        le=0.05,
        description="Safety margin of the sphere cost (m); the gripper spheres are already "
        "conservative (up to 4.6 mm into the closing region).",
    )
    evaluator_steps: Annotated[int, Field(ge=0, le=20), BeforeValidator(_whole_number)] | None = (
        Field(
            None,
            description="Steps up the learned evaluator's log P(success) at the sampling loop's "
            "last guidance calls (forward differences, at most 5 mm and 5° each; each one "
            "evaluator call of 7 × num_grasps poses). Default "
            f"{defaults.EVALUATOR_GUIDANCE_STEPS} where the model has an evaluator, else 0; more "
            "than 0 on a model without one is a 422 naming this field. Needs guidance.enabled.",
        )
    )


class TablePlaneOptions(_Options):
    normal: Vector3 = Field(
        description="Unit normal [x, y, z] of the table plane in the base frame, pointing up "
        "(within 30° of +z). Unit length and the tilt are the service's checks (a JSON Schema "
        "cannot state them): 422 table.plane.normal."
    )
    offset: float = Field(
        description="The plane is {x : normal · x = offset} in the base frame (m), within "
        "±max_coordinate."
    )


class TableOptions(_Options):
    # Where the table is: at most one of height, plane and estimate (gdn_service.validate);
    # none of them: the lowest base-frame z of the points (the object rests on the table).
    # Stated in the schema too: table points only with estimate, one of points and points_b64.
    model_config = ConfigDict(
        json_schema_extra={
            "not": {
                "anyOf": [
                    _not_both(_given("height", _NUMBER), _given("plane", _OBJECT)),
                    _not_both(_given("height", _NUMBER), _given("estimate", _TRUE)),
                    _not_both(_given("plane", _OBJECT), _given("estimate", _TRUE)),
                    _not_both(_given("points", _ARRAY), _given("points_b64", _STRING)),
                ]
            },
            "if": {"anyOf": [_given("points", _ARRAY), _given("points_b64", _STRING)]},
            "then": _given("estimate", _TRUE),
        }
    )
    filter: bool = Field(True, description="Reject grasps whose gripper reaches the table.")
    guide: bool = Field(
        True,
        description="With guidance enabled: the table's half-space cost joins the collision "
        "cost, pushing grasps off the table instead of leaving them to the filter.",
    )
    height: float | None = Field(
        None,
        description="z of a horizontal table plane in the base frame (m), within "
        "±max_coordinate; null: the lowest base-frame z of the points (the object rests on the "
        "table).",
    )
    plane: TablePlaneOptions | None = Field(
        None, description="Instead of height: a table plane of any tilt (within 30° of level)."
    )
    estimate: bool = Field(
        False,
        description="Instead of height: fit the plane (RANSAC) to `table.points` (or "
        "`table.points_b64`), points of the table seen by the camera, or without them to the "
        "request's scene points (`scene_points`, `depth.scene`); 422 when they hold none (a "
        "geometric check, not the schema's).",
    )
    points: Points | None = Field(
        None,
        description="Camera-frame points of the table for `estimate` (30 to max_points, each "
        "coordinate within ±max_coordinate).",
    )
    points_b64: PointsB64 | None = Field(
        None, description="Instead of table.points: base64 of little-endian float32, n × 3."
    )
    margin: float = Field(
        TABLE_MARGIN,
        ge=0.0,
        le=0.1,
        description="Clearance the gripper's collision hulls (the meshes PyBullet collides, "
        "without its 1 mm margin) keep above it (m).",
    )


class CleaningOptions(_Options):
    """The cloud's cleaning before the model sees it (`gdn_inference.cleaning`): what a real
    depth camera and instance segmenter add to an object's cloud. `counts` says what each
    stage dropped, `timings_ms.clean` what it took."""

    table: bool = Field(
        True,
        description="With a table that is known (table.height, table.plane, table.estimate) and "
        "the table filter on: drop the cloud's points below it or at most table_band above it, "
        "the table's (a mask grown onto it; counts.removed_table_points). A table taken from "
        "the cloud's lowest point drops none: that point is the object's.",
    )
    table_band: float = Field(
        defaults.CLEANING_TABLE_BAND,
        ge=0.0,
        le=0.05,
        description="Height above the table (m) under which a point is the table's.",
    )
    detached: bool = Field(
        True,
        description="Drop the cloud's small detached parts (flying pixels, a segmenter's false "
        "blobs): parts, cells of part_size touching, with less than min_part_fraction of its "
        "points; the largest part is always kept (counts.removed_detached_points). A clean view "
        "of one object is one part.",
    )
    part_size: float = Field(
        defaults.CLEANING_PART_SIZE,
        ge=0.002,
        le=0.05,
        description="Cell size of the connected parts (m): points closer than it share a part.",
    )
    min_part_fraction: float = Field(
        defaults.CLEANING_MIN_PART_FRACTION,
        ge=0.0,
        lt=1.0,
        description="Parts with fewer than this fraction of the cloud's points are dropped.",
    )
    edges: bool = Field(
        False,
        description="A depth request: drop the object's flying pixels, whose depth lies between "
        "their two neighbours' along a row or a column and more than edge_jump from each (a "
        "reading mixing the object's rim and the background; counts.removed_edge_points). Off "
        "by default: a clean image's steep walls (inside a mug) pass the same test.",
    )
    edge_jump: float = Field(
        defaults.CLEANING_EDGE_JUMP,
        ge=0.001,
        le=0.5,
        description="Depth difference to each neighbour (m) past which a pixel is flying.",
    )
    erode_mask: Int = Field(
        0,
        ge=0,
        le=10,
        description="A depth request with a mask: the mask shrunk by this many pixels (each a "
        "step of its 4-neighbour erosion) before its pixels become the cloud, for a segmenter "
        "whose masks run a few pixels onto the table and the background "
        "(counts.removed_eroded_points). 0: off.",
    )
    outliers: bool | None = Field(
        None,
        description="Statistical outlier removal (k = 16 neighbours, 2.5 σ; "
        "counts.removed_outlier_points); null: the service's GDN_REMOVE_OUTLIERS (off by "
        "default).",
    )


MIN_FOCAL_PX = 1.0
MAX_FOCAL_PX = 1e6
MAX_PRINCIPAL_PX = 1e6


class DepthIntrinsics(_Options):
    """Pinhole intrinsics of the depth image (pixels; `gdn_core.camera`: pixel (u, v) is column
    u, row v, its centre at (u, v); OpenCV's optical frame, x right, y down, z forward)."""

    # Bounds of a real pinhole camera: a focal length under a pixel or a principal point far off
    # the image back-projects pixels to overflowing or meaningless rays (blamed here, not on the
    # image's points).
    fx: float = Field(
        ge=MIN_FOCAL_PX, le=MAX_FOCAL_PX, description="Focal length along u (pixels)."
    )
    fy: float = Field(
        ge=MIN_FOCAL_PX, le=MAX_FOCAL_PX, description="Focal length along v (pixels)."
    )
    cx: float = Field(
        ge=-MAX_PRINCIPAL_PX, le=MAX_PRINCIPAL_PX, description="Principal point u (pixels)."
    )
    cy: float = Field(
        ge=-MAX_PRINCIPAL_PX, le=MAX_PRINCIPAL_PX, description="Principal point v (pixels)."
    )
    width: Annotated[int, Field(ge=1), BeforeValidator(_whole_number)] = Field(
        description="Image columns."
    )
    height: Annotated[int, Field(ge=1), BeforeValidator(_whole_number)] = Field(
        description="Image rows."
    )


class RunLengthMask(_Strict):
    """A mask as run lengths over the pixels in row-major order (row 0 left to right, then row
    1, …), alternating background and object and starting with background (a first count of 0
    when pixel (0, 0) is the object's); the counts sum to width × height."""

    counts: list[Annotated[int, Field(ge=0), BeforeValidator(_whole_number)]] = Field(
        description="Run lengths: background, object, background, …"
    )
    order: Literal["row-major"] = Field("row-major", description="Pixel order of the runs.")


class DepthInput(_Options):
    """A depth image to back-project (instead of points): the camera-frame cloud of its valid
    pixels (depth > 0 and finite, at most max_depth; inside the mask when one is given)."""

    image: Base64Bytes = Field(
        description="base64 of the image: with encoding png16_mm a 16-bit grayscale PNG of "
        "depth in millimetres; with f32_m raw little-endian float32 metres, height × width "
        "row-major. 0 (and NaN) is no return."
    )
    encoding: Literal["png16_mm", "f32_m"] = Field(description="How `image` holds the depth.")
    intrinsics: DepthIntrinsics
    mask: Base64Bytes | RunLengthMask | None = Field(
        None,
        description="The target object's pixels: base64 of a single-channel PNG of the image's "
        "size (nonzero = object), or run lengths; null: every valid pixel.",
    )
    max_depth: float | None = Field(
        None,
        gt=0.0,
        description="Drop pixels farther than this (m): the background behind the object, "
        "far flying pixels. null: no limit.",
    )
    scene: bool = Field(
        False,
        description="Also take the valid pixels outside the mask (within max_depth) as the "
        "scene, as `scene_points` would send them: the other objects and the table, which "
        "grasps must not hit. Needs a mask; not with scene_points.",
    )


class ApproachConstraint(_Options):
    direction: Vector3 = Field(
        description="[x, y, z] in the base frame (normalised by the service; not the zero "
        "vector): the approach (hand +z) the grasps should have, e.g. [0, 0, -1] for top-down "
        "grasps."
    )
    max_angle_deg: float = Field(
        gt=0.0, le=180.0, description="Largest angle between a grasp's approach and direction."
    )


class Workspace(_Options):
    min: Vector3 = Field(description="[x, y, z] lower corner of the box, base frame (m).")
    max: Vector3 = Field(
        description="[x, y, z] upper corner of the box, base frame (m); ≥ min on every axis."
    )


Vector2 = Annotated[list[float], WithJsonSchema(_array(_NUMBER, 2))]
Vector4 = Annotated[list[float], WithJsonSchema(_array(_NUMBER, 4))]


class TargetOptions(_Options):
    """A mask-free request's object: the service segments it from the whole view (the table
    plane, then the connected part at the target; `gdn_inference.segment`)."""

    # exactly one of the three given (not null)
    model_config = ConfigDict(
        json_schema_extra={
            "oneOf": [
                {"required": [name], "properties": {name: {"type": "array"}}}
                for name in ("pixel", "box", "point")
            ]
        }
    )
    pixel: Vector2 | None = Field(
        None, description="[u, v]: a pixel of the object in the depth image (column, row)."
    )
    box: Vector4 | None = Field(
        None,
        description="[u_min, v_min, u_max, v_max]: a box around the object in the depth image "
        "(pixels); the part with the most points inside it.",
    )
    point: Vector3 | None = Field(
        None, description="[x, y, z]: a point on the object, base frame (m)."
    )
    reach: float = Field(
        0.02,
        gt=0.0,
        le=0.5,
        description="With point: how near it a point of the view must lie (m).",
    )


class GraspRequest(_Strict):
    # The limits that are settings the schema states as the served settings' (openapi.yaml:
    # the defaults; the app's description says so). What it cannot state gdn_service.validate
    # checks (422 naming the field). Stated here too: exactly one cloud; scene points in one
    # form, and not with depth.scene.
    model_config = ConfigDict(
        json_schema_extra={
            "oneOf": [
                _given("points", _ARRAY),
                _given("points_b64", _STRING),
                _given("depth", _OBJECT),
            ],
            "not": {
                "anyOf": [
                    _not_both(_given("scene_points", _ARRAY), _given("scene_points_b64", _STRING)),
                    _not_both(
                        _given("depth", {"type": "object", **_given("scene", _TRUE)}),
                        {
                            "anyOf": [
                                _given("scene_points", _ARRAY),
                                _given("scene_points_b64", _STRING),
                            ]
                        },
                    ),
                ]
            },
        }
    )

    points: Points | None = Field(
        None,
        description="Camera-frame points [[x, y, z], …] in metres (min_points to max_points, "
        "each coordinate within ±max_coordinate: 64 to 200 000 and ±100 m by default); exactly "
        "one of points, points_b64 (the fast path) and depth.",
    )
    points_b64: PointsB64 | None = Field(
        None,
        description="Instead of points, and the fast path: base64 of little-endian float32, "
        "n × 3 row-major (a quarter of the bytes of `points`, no per-number JSON parse).",
    )
    depth: DepthInput | None = Field(
        None,
        description="Instead of points: a depth image, its intrinsics and the object's mask; "
        "the service back-projects it (as many valid pixels as points may be sent).",
    )
    scene_points: Points | None = Field(
        None,
        description="Camera-frame points of the object's surroundings (the other objects, the "
        "table), metres, 1 to the service's max_scene_points: the guidance pushes grasps off "
        "them and the grasps that hit them are rejected (counts.rejected_scene). Those within "
        "1 cm above the table plane are the table's, which the table filter handles exactly. "
        "The model sees the object's cloud alone. With table.estimate and no table.points, "
        "the table plane is fitted to them.",
    )
    scene_points_b64: PointsB64 | None = Field(
        None,
        description="Instead of scene_points: base64 of little-endian float32, n × 3 row-major.",
    )
    camera_pose: Pose | None = Field(
        None,
        description="T_base_camera, 4 × 4 row-major rigid transform; default identity (the "
        "points are then already in the base frame). The last row is [0, 0, 0, 1] and the "
        "translation within ±max_coordinate; that the rotation is orthonormal with det +1 "
        "(within pose_tolerance) a JSON Schema cannot state: the service checks it (422 "
        "camera_pose). The base frame's +z points up: the model "
        "sees the cloud from the camera rolled upright about its optical axis (any roll gives "
        "the same grasps), and the table filter measures heights along +z.",
    )
    num_grasps: Int = Field(
        100, ge=1, description="Candidates sampled (at most the service's max_grasps)."
    )
    top_k: Int = Field(
        10,
        ge=1,
        description="How many ranked grasps to return (≤ num_grasps: the service's check, "
        "which a JSON Schema cannot state).",
    )
    # Checks across fields (one cloud, top_k ≤ num_grasps) are gdn_service.validate's, so the
    # error names the field.
    sampler: SamplerOptions = Field(default_factory=SamplerOptions)
    guidance: GuidanceOptions = Field(default_factory=GuidanceOptions)
    table: TableOptions = Field(default_factory=TableOptions)
    cleaning: CleaningOptions = Field(default_factory=CleaningOptions)
    ranking: Literal["evaluator", "heuristic"] | None = Field(
        None,
        description="What ranks the grasps: the model's learned evaluator (score = calibrated "
        "P(success)) or the hand-tuned heuristic (support × antipodal² × clearance); default "
        "the evaluator when the model has one (GET /v1/model: metadata.evaluator).",
    )
    min_score: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Drop ranked grasps scoring below this (counts.rejected_score says how many).",
    )
    refine_steps: Int = Field(
        0,
        ge=0,
        description="Refine the ranked grasps by this many steps of ascent on the learned "
        "evaluator's log P(success) (central differences; at most 5 mm and 3° a step, a step "
        "taken only when it raises the score and the moved grasp passes the table, collision, "
        "scene, approach and workspace filters), then rank them again (counts.refined: how many "
        "moved; timings_ms.refine). 0: off. At most the service's max_refine_steps; needs the "
        "evaluator's ranking. On held-out objects it raised the evaluator's scores, not the "
        "physics success, and added ~100 ms a step (MODEL.md, 'Refinement').",
    )
    # ≤ 2⁵³ − 1: every integer up to it is exact as a JSON number read as a double, so the
    # schema's bound and the service's agree (at 2⁶³ a double's spacing is 2048)
    seed: Annotated[int, Field(ge=0, le=2**53 - 1), BeforeValidator(_whole_number)] | None = Field(
        None, description="Same request + seed + model ⇒ the same grasps (0 to 2⁵³ − 1)."
    )
    approach_constraint: ApproachConstraint | None = Field(
        None,
        description="Reject grasps whose approach is farther than max_angle_deg from direction "
        "(counts.rejected_approach).",
    )
    workspace: Workspace | None = Field(
        None,
        description="Reject grasps whose grasp centre lies outside this box "
        "(counts.rejected_workspace).",
    )
    min_grasps: Int = Field(
        0,
        ge=0,
        description="When fewer grasps survive, sample num_grasps more (up to the service's "
        "max_sample_rounds rounds in all); 0: one round. At most top_k (the service's check).",
    )
    target: TargetOptions | None = Field(
        None,
        description="No instance mask: the cloud (points, or every valid pixel of depth) is the "
        "whole view, and the service takes as the object the connected part above the table "
        "(the table given, else fitted to the view) at this target; the rest of the view is "
        "the scene. counts.target_points says how many points it took. pixel and box need "
        "depth; not with depth.mask, depth.scene or scene points.",
    )


class Grasp(BaseModel):
    pose: Matrix4 = Field(description="T_base_hand, 4 × 4 row-major, panda_hand link frame.")
    position: list[float] = Field(description="[x, y, z] of the panda_hand origin, base frame.")
    quaternion: list[float] = Field(description="[x, y, z, w] orientation, base frame.")
    width: float = Field(
        description="Opening to approach with (m): twice the largest |y| (hand frame) of the "
        "observed points between the open fingers plus 1 cm of clearance, within [0, 0.08]; "
        "0.08 (open) when none lies between them."
    )
    approach: list[float] = Field(description="Unit approach vector (hand +z), base frame.")
    grasp_centre: list[float] = Field(
        description="[x, y, z] of the point between the finger tips (hand origin + 0.105 m "
        "along the approach), base frame."
    )
    contact_points: list[list[float]] | None = Field(
        description="[[x, y, z] left finger, [x, y, z] right finger], base frame: the observed "
        "points the closing fingers meet first; null when none lies between them."
    )
    score: float = Field(
        ge=0.0,
        le=1.0,
        description="With ranking 'evaluator': the calibrated probability that the grasp lifts "
        "the object (the physics test's success). With 'heuristic': a score in [0, 1], higher "
        "is better, not a probability.",
    )
    rank: int = Field(ge=1, description="1 for the best grasp.")


class Counts(BaseModel):
    sampled: int
    rejected_table: int
    rejected_collision: int = Field(description="Grasps past the table filter hitting the cloud.")
    rejected_scene: int = Field(
        description="Grasps past the table and cloud filters hitting the scene points."
    )
    rejected_score: int = Field(description="Ranked grasps below min_score.")
    rejected_approach: int = Field(
        description="Grasps past the table, collision, scene and score filters outside the "
        "approach_constraint."
    )
    rejected_workspace: int = Field(
        description="Grasps past those filters and the approach constraint whose grasp centre "
        "is outside the workspace."
    )
    rounds: int = Field(description="Sampling rounds run (more than 1 with min_grasps).")
    cloud_points: int = Field(
        0, description="Points of the object's cloud as received (a depth image's: after edges)."
    )
    removed_eroded_points: int = Field(
        0, description="A depth mask's valid pixels the erosion dropped (cleaning.erode_mask)."
    )
    removed_edge_points: int = Field(
        0, description="A depth image's flying pixels dropped (cleaning.edges)."
    )
    target_points: int = Field(
        0, description="A target's request: the view's points taken as the object (0: none)."
    )
    removed_table_points: int = Field(
        0, description="Cloud points dropped as the table's (cleaning.table_band)."
    )
    removed_outlier_points: int = Field(
        0, description="Cloud points dropped as outliers (cleaning.outliers)."
    )
    removed_detached_points: int = Field(
        0, description="Cloud points of small detached parts dropped (cleaning.detached)."
    )
    returned: int
    refined: int = Field(
        0,
        description="Ranked grasps (past the table, collision and scene filters) that "
        "refine_steps moved; 0 without refinement.",
    )


class SamplerUsed(BaseModel):
    """The sampler the request ran, with the service's defaults filled in."""

    method: Literal["ddim", "ddpm"]
    steps: int = Field(description="Denoising steps run (DDPM: the model's N; a CVAE: 0).")
    eta: float | None = Field(description="DDIM η; null for DDPM.")
    temperature: float = Field(description="Low-temperature α.")


class ModelInfo(BaseModel):
    name: str
    version: str
    sha256: str


class Timings(BaseModel):
    preprocess: float
    encode: float
    denoise: float
    guidance: float
    filter: float
    total: float
    refine: float = Field(0.0, description="Refinement (refine_steps); 0 without.")
    clean: float = Field(0.0, description="The cloud's cleaning (`cleaning`).")


class GraspResponse(BaseModel):
    grasps: list[Grasp]
    counts: Counts
    ranking: Literal["evaluator", "heuristic"] = Field(description="What ranked the grasps.")
    sampler: SamplerUsed
    model: ModelInfo
    timings_ms: Timings
    reason: str | None = Field(
        None,
        description="Why no grasp, or fewer than min_grasps, is returned (the filters that "
        "rejected them); null otherwise.",
    )


class ErrorDetail(BaseModel):
    field: str = Field(description="Dotted path of the offending field, e.g. 'camera_pose'.")
    reason: str


class ErrorResponse(BaseModel):
    error: str = Field(description="What kind of error: invalid_request, too_large, busy, …")
    details: list[ErrorDetail] = Field(default_factory=list)
