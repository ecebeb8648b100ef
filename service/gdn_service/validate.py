"""Step 1 of the pipeline: a parsed request → checked NumPy arrays, or an `InputError` (→ 422).

Schema-level checks (types, ranges, unknown fields) are pydantic's; this module checks what a
schema cannot: finiteness, shapes, the point-count limits, degenerate clouds, rigid poses and the
limits that come from the settings. Nothing is silently repaired.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass

import numpy as np

from gdn_core import defaults, gripper
from gdn_core.frames import rigidity_error, transform_points
from gdn_core.table import (
    MAX_TABLE_TILT_DEG,
    MIN_TABLE_POINTS,
    NoPlaneError,
    TablePlane,
    fit_table_plane,
)
from gdn_inference.sampling import sampler_mismatch
from gdn_inference.segment import Target, segment_at_target
from gdn_service.depth import depth_clouds, depth_view
from gdn_service.input_error import InputError, decode_base64
from gdn_service.schemas import GraspRequest, TableOptions
from gdn_service.settings import ServiceSettings


@dataclass(frozen=True)
class GraspConstraints:
    """The request's own constraints on a grasp, base frame: the approach cone (a unit
    direction and the largest angle from it) and the workspace box (its min and max corners)
    that the grasp centre must lie in; each None without."""

    direction: np.ndarray | None = None  # (3,)
    max_angle_deg: float = 90.0
    box: tuple[np.ndarray, np.ndarray] | None = None  # (3,), (3,)

    @property
    def any(self) -> bool:
        return self.direction is not None or self.box is not None

    def within_cone(self, T_base_hand: np.ndarray) -> np.ndarray:
        """(n,) bool: the approach (hand +z) of T_base_hand (n, 4, 4) within max_angle_deg of
        the direction (all True without one)."""
        if self.direction is None:
            return np.ones(len(T_base_hand), dtype=bool)
        cos = T_base_hand[:, :3, 2] @ self.direction
        return cos >= math.cos(math.radians(self.max_angle_deg)) - 1e-12

    def inside_box(self, T_base_hand: np.ndarray) -> np.ndarray:
        """(n,) bool: the grasp centre of T_base_hand (n, 4, 4) inside the box (all True
        without one)."""
        if self.box is None:
            return np.ones(len(T_base_hand), dtype=bool)
        centres = T_base_hand[:, :3, 3] + gripper.GRASP_CENTRE_Z * T_base_hand[:, :3, 2]
        return np.all((centres >= self.box[0]) & (centres <= self.box[1]), axis=1)

    def __call__(self, T_base_hand: np.ndarray) -> np.ndarray:
        """(n,) bool: within the cone and inside the box."""
        return self.within_cone(T_base_hand) & self.inside_box(T_base_hand)


@dataclass(frozen=True)
class CheckedRequest:
    points_camera: np.ndarray  # (n, 3) float64
    T_base_camera: np.ndarray  # (4, 4)
    request: GraspRequest
    # the table in the base frame; None: the lowest point of the cloud (or no table filter)
    table_plane: TablePlane | None = None
    # (m, 3) float64 camera-frame points of the surroundings, None without
    scene_camera: np.ndarray | None = None
    constraints: GraspConstraints = GraspConstraints()
    # the depth image's flying pixels dropped from the object's cloud (cleaning.edges)
    removed_edges: int = 0
    # the depth mask's valid pixels its erosion dropped (cleaning.erode_mask)
    removed_eroded: int = 0
    # a mask-free request's object: the view's points taken at the target (0: no target)
    target_points: int = 0


def points_to_b64(points: np.ndarray) -> str:
    """(n, 3) points → a `points_b64` field: little-endian float32 xyz triples in base64 (the
    format `_decode_b64` reads; the fast path of a request's clouds)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    return base64.b64encode(np.ascontiguousarray(points, dtype="<f4").tobytes()).decode("ascii")


def _decode_b64(text: str, field: str = "points_b64") -> np.ndarray:
    raw = decode_base64(text, field)
    if len(raw) % 12:
        raise InputError(
            field, f"{len(raw)} bytes is not a whole number of float32 xyz triples (12 B)"
        )
    return np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float64)


def _check_finite_and_near(points: np.ndarray, field: str, settings: ServiceSettings) -> None:
    """InputError naming `field` when a point (n, 3) is NaN or infinite, or lies beyond the
    settings' max_coordinate (a cloud in millimetres, most often)."""
    # two reductions decide the usual case (NaN propagates through min and max); only a bad
    # cloud pays for the per-point search that names its first bad point
    lo, hi = float(points.min()), float(points.max())
    if np.isfinite(lo) and np.isfinite(hi) and max(-lo, hi) <= settings.max_coordinate:
        return
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise InputError(field, f"{int(bad.sum())} points are NaN or infinite (first: {first})")
    far = np.abs(points).max(axis=1) > settings.max_coordinate
    if far.any():
        first = int(np.argmax(far))
        raise InputError(
            field,
            f"{int(far.sum())} points have a coordinate beyond ±{settings.max_coordinate:g} m "
            f"(first: {first}, {points[first].tolist()}); units are metres",
        )


def check_points(
    points: np.ndarray,
    field: str,
    settings: ServiceSettings,
    min_points: int | None = None,
    max_points: int | None = None,
) -> np.ndarray:
    """(n, 3) finite, within the count limits (min_points, max_points: default the settings'),
    spanning a surface (not one point or a line)."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(field, f"must be a list of [x, y, z] triples, got shape {points.shape}")
    n = len(points)
    fewest = settings.min_points if min_points is None else min_points
    most = settings.max_points if max_points is None else max_points
    if n < fewest:
        raise InputError(field, f"{n} points, fewer than the minimum {fewest}")
    if n > most:
        raise InputError(field, f"{n} points, more than the maximum {most}")
    _check_finite_and_near(points, field, settings)
    # singular values of the centred cloud (every k-th point of it): a line has one non-zero,
    # a point none
    sample = points[:: max(1, n // 4096)]
    s = np.linalg.svd(sample - sample.mean(axis=0), compute_uv=False)
    if s[0] <= 1e-9:
        raise InputError(field, "all points are identical")
    if s[1] <= 1e-6 * s[0]:
        raise InputError(field, "the points are collinear: no surface to grasp")
    return points


def check_declared_sizes(sizes: dict[str, int], settings: ServiceSettings) -> None:
    """Sizes known before anything is converted (a gRPC message's repeated fields and packed
    bytes: `grpc_convert.declared_sizes`): over a limit is the InputError the checks of the
    converted request give, before the message becomes Python lists."""
    for field, n in sizes.items():
        if field == "depth.mask.counts":
            if n > settings.max_depth_pixels + 1:
                raise InputError(
                    field,
                    f"{n} runs, more than the largest image's {settings.max_depth_pixels} "
                    "pixels + 1",
                )
        elif field.startswith("scene_points"):
            if n > settings.max_scene_points:
                raise InputError(
                    field,
                    f"{n} points, more than the maximum {settings.max_scene_points} scene points",
                )
        elif n > settings.max_points:
            raise InputError(field, f"{n} points, more than the maximum {settings.max_points}")


def check_pose(pose: list[list[float]] | None, settings: ServiceSettings) -> np.ndarray:
    """camera_pose → T_base_camera (4, 4): rigid within settings.pose_tolerance."""
    if pose is None:
        return np.eye(4)
    rows = [len(row) for row in pose]
    if rows != [4, 4, 4, 4]:
        raise InputError("camera_pose", f"must be 4 × 4 (row-major), got rows of lengths {rows}")
    T = np.asarray(pose, dtype=np.float64)
    if not np.isfinite(T).all():
        raise InputError("camera_pose", "contains NaN or infinite values")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=settings.pose_tolerance):
        raise InputError("camera_pose", f"bottom row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if np.linalg.det(T[:3, :3]) < 0:
        raise InputError(
            "camera_pose", "the rotation is a reflection (det R < 0): a left-handed frame?"
        )
    orth, det = rigidity_error(T)
    if orth > settings.pose_tolerance or det > settings.pose_tolerance:
        raise InputError(
            "camera_pose",
            f"rotation is not orthonormal with det 1 within {settings.pose_tolerance:g} "
            f"(max |RᵀR − I| = {orth:.2g}, |det R − 1| = {det:.2g})",
        )
    if np.abs(T[:3, 3]).max() > settings.max_coordinate:
        raise InputError(
            "camera_pose",
            f"translation {T[:3, 3].tolist()} beyond ±{settings.max_coordinate:g} m; "
            "units are metres",
        )
    return T


def evaluator_steps(request: GraspRequest, has_evaluator: bool) -> int:
    """The request's guidance.evaluator_steps, else the service's default where the model has
    an evaluator (0 without guidance)."""
    g = request.guidance
    if not g.enabled:
        return 0
    if g.evaluator_steps is not None:
        return g.evaluator_steps
    return defaults.EVALUATOR_GUIDANCE_STEPS if has_evaluator else 0


def request_cost(
    request: GraspRequest,
    num_diffusion_steps: int | None,
    max_sample_rounds: int,
    has_evaluator: bool = False,
) -> tuple[int, str]:
    """The request's cost (what GDN_MAX_REQUEST_COST bounds) and how it is made up: num_grasps
    × sampling rounds × (denoising steps × guidance passes per step + 7 poses × the
    evaluator's guidance steps, `evaluator_steps`) × (1 + refine_steps)."""
    s, g = request.sampler, request.guidance
    if num_diffusion_steps is None:  # a CVAE: one decoder pass
        steps, steps_from = 1, "1 decoder pass"
    elif s.method == "ddpm":
        steps, steps_from = num_diffusion_steps, "DDPM's"
    else:
        steps, steps_from = s.steps or defaults.DDIM_STEPS, "sampler.steps"
    passes = 1
    if g.enabled:
        steps += g.steps_at_zero
        steps_from += " + guidance.steps_at_zero"
        passes += g.inner_steps
    rounds = max_sample_rounds if request.min_grasps > 0 else 1
    steps_up = evaluator_steps(request, has_evaluator)
    per_grasp = steps * passes + 7 * steps_up
    cost = request.num_grasps * rounds * per_grasp * (1 + request.refine_steps)
    terms = (
        f"num_grasps {request.num_grasps} × rounds {rounds}"
        + (" (min_grasps)" if rounds > 1 else "")
        + f" × (steps {steps} ({steps_from}) × (1 + guidance.inner_steps) {passes}"
        + (f" + 7 × guidance.evaluator_steps {steps_up}" if steps_up else "")
        + f") × (1 + refine_steps) {1 + request.refine_steps}"
    )
    return cost, terms


def check_cost(
    request: GraspRequest,
    settings: ServiceSettings,
    num_diffusion_steps: int | None,
    has_evaluator: bool = False,
) -> None:
    """InputError naming num_grasps when the request costs more than settings.max_request_cost."""
    cost, terms = request_cost(
        request, num_diffusion_steps, settings.max_sample_rounds, has_evaluator
    )
    if cost > settings.max_request_cost:
        raise InputError(
            "num_grasps",
            f"the request costs {cost} = {terms}, more than the maximum "
            f"{settings.max_request_cost} (GDN_MAX_REQUEST_COST): ask for fewer grasps, steps, "
            "guidance or refinement",
        )


def check_request(
    request: GraspRequest,
    settings: ServiceSettings,
    num_diffusion_steps: int | None,
    model_kind: str = "gdn",
    has_evaluator: bool = False,
) -> CheckedRequest:
    """Everything `GraspRequest`'s schema cannot check; InputError names the field.

    model_kind is the served model's (`gdn`, `euclidean` or `cvae`): collision guidance needs
    GDN's SO(3) × R³ poses, and GDN-Euclidean's DDIM is deterministic.
    """
    check_options(request, settings, num_diffusion_steps, model_kind, has_evaluator)
    constraints = check_constraints(request)
    T_base_camera = check_pose(request.camera_pose, settings)
    if request.target is not None:
        return _target_request(request, settings, T_base_camera, constraints)
    points_camera, scene, scene_field, (removed_edges, removed_eroded) = _request_clouds(
        request, settings
    )
    scene_for_table = None if scene is None else (scene, scene_field)
    return CheckedRequest(
        points_camera=points_camera,
        T_base_camera=T_base_camera,
        request=request,
        table_plane=check_table(
            request.table, settings, T_base_camera, request.seed, scene_for_table
        ),
        scene_camera=scene,
        constraints=constraints,
        removed_edges=removed_edges,
        removed_eroded=removed_eroded,
    )


def _target_request(
    request: GraspRequest,
    settings: ServiceSettings,
    T_base_camera: np.ndarray,
    constraints: GraspConstraints,
) -> CheckedRequest:
    """A mask-free request: the whole view (every valid pixel of depth, or the points sent),
    the table (given, or fitted to the view), the object the part at the target
    (`gdn_inference.segment`), the rest of the view its scene."""
    t = request.target
    given = [n for n in ("pixel", "box", "point") if getattr(t, n) is not None]
    if len(given) != 1:
        raise InputError("target", "give exactly one of target.pixel, target.box, target.point")
    if request.scene_points is not None or request.scene_points_b64 is not None:
        raise InputError("scene_points", "a target's scene is the rest of the view already")
    pixels = None
    if request.depth is not None:
        view, pixels = depth_view(request.depth, settings)
        field = "depth.image"
        k = request.depth.intrinsics
        if t.pixel is not None and not (0 <= t.pixel[0] < k.width and 0 <= t.pixel[1] < k.height):
            raise InputError("target.pixel", f"{t.pixel} is off the {k.width} × {k.height} image")
    else:
        if given[0] != "point":
            raise InputError(f"target.{given[0]}", "needs a depth image: points have no pixels")
        field = "points" if request.points is not None else "points_b64"
        raw = _points_array(request.points, field) if request.points is not None else None
        view = raw if raw is not None else _decode_b64(request.points_b64 or "")
    view = check_points(view, field, settings, max_points=settings.max_scene_points)
    table = check_table(request.table, settings, T_base_camera, request.seed, (view, field))
    if table is None:  # not given: the view's own table plane
        options = request.table.model_copy(update={"estimate": True})
        table = check_table(options, settings, T_base_camera, request.seed, (view, field))
    target = Target(
        pixel=tuple(t.pixel) if t.pixel is not None else None,
        box=tuple(t.box) if t.box is not None else None,
        point=np.asarray(t.point, dtype=np.float64) if t.point is not None else None,
        reach=t.reach,
    )
    found = segment_at_target(view, pixels, T_base_camera, table, target)
    return CheckedRequest(
        points_camera=check_points(found.object_camera, f"target.{given[0]}", settings),
        T_base_camera=T_base_camera,
        request=request,
        table_plane=table,
        scene_camera=found.scene_camera if len(found.scene_camera) else None,
        constraints=constraints,
        target_points=len(found.object_camera),
    )


def check_options(
    request: GraspRequest,
    settings: ServiceSettings,
    num_diffusion_steps: int | None,
    model_kind: str,
    has_evaluator: bool,
) -> None:
    """The sampler, the counts, the ranking, the refinement and the cost against the served
    model and the settings' limits (InputError names the field)."""
    g = request.guidance
    mismatch = sampler_mismatch(
        model_kind,
        g.enabled,
        request.sampler.method,
        request.sampler.eta,
        evaluator_guided=bool(g.evaluator_steps),
        has_evaluator=has_evaluator,
    )
    if mismatch is not None:
        raise InputError(*mismatch)
    clouds = [n for n in ("points", "points_b64", "depth") if getattr(request, n) is not None]
    if len(clouds) != 1:
        raise InputError("points", "send exactly one of points, points_b64 and depth")
    if request.top_k > request.num_grasps:
        raise InputError("top_k", f"{request.top_k} exceeds num_grasps ({request.num_grasps})")
    if request.num_grasps > settings.max_grasps:
        raise InputError(
            "num_grasps", f"{request.num_grasps} exceeds the maximum {settings.max_grasps}"
        )
    s = request.sampler
    if s.method == "ddpm" and s.steps is not None and s.steps != num_diffusion_steps:
        raise InputError(
            "sampler.steps",
            f"DDPM runs the model's {num_diffusion_steps} steps; got {s.steps} (use ddim)",
        )
    too_many = num_diffusion_steps is not None and (s.steps or 0) > num_diffusion_steps
    if s.method == "ddim" and too_many:
        raise InputError(
            "sampler.steps", f"{s.steps} exceeds the model's {num_diffusion_steps} steps"
        )
    if request.ranking == "evaluator" and not has_evaluator:
        raise InputError("ranking", "the served model has no learned evaluator: use 'heuristic'")
    check_refine(request, settings, has_evaluator)
    check_cost(request, settings, num_diffusion_steps, has_evaluator)
    if request.min_grasps > request.top_k:
        raise InputError(
            "min_grasps", f"{request.min_grasps} exceeds top_k ({request.top_k}), the most returned"
        )


def _request_clouds(
    request: GraspRequest, settings: ServiceSettings
) -> tuple[np.ndarray, np.ndarray | None, str | None, int]:
    """The object's camera-frame cloud (n, 3), the scene's (m, 3) or None, the field the scene
    came from (None without one), and the pixels a depth image's cloud lost (its flying pixels,
    its mask's erosion)."""
    scene_given = request.scene_points is not None or request.scene_points_b64 is not None
    if request.scene_points is not None and request.scene_points_b64 is not None:
        raise InputError("scene_points", "send one of scene_points and scene_points_b64")
    if scene_given and request.depth is not None and request.depth.scene:
        raise InputError("scene_points", "send scene points or depth.scene: true, not both")
    scene, scene_field, removed = None, None, (0, 0)
    if request.points is not None:
        points = _points_array(request.points, "points")
        field = "points"
    elif request.depth is not None:
        # back-projected here: from now on, one code path with sent points
        c = request.cleaning
        points, scene, *counts = depth_clouds(
            request.depth, settings, c.edge_jump if c.edges else None, c.erode_mask
        )
        removed = (counts[0], counts[1])
        field, scene_field = "depth.image", "depth.scene"
    else:
        points = _decode_b64(request.points_b64 or "")
        field = "points_b64"
    points_camera = check_points(points, field, settings)
    if request.scene_points is not None:
        scene_field = "scene_points"
        scene = check_scene_points(
            _points_array(request.scene_points, scene_field), scene_field, settings
        )
    elif request.scene_points_b64 is not None:
        scene_field = "scene_points_b64"
        scene = check_scene_points(
            _decode_b64(request.scene_points_b64, scene_field), scene_field, settings
        )
    return points_camera, scene, scene_field, removed


def check_refine(request: GraspRequest, settings: ServiceSettings, has_evaluator: bool) -> None:
    """refine_steps within the settings' max_refine_steps, and something to refine with: the
    model's learned evaluator, ranking by it."""
    steps = request.refine_steps
    if steps == 0:
        return
    if steps > settings.max_refine_steps:
        raise InputError("refine_steps", f"{steps} exceeds the maximum {settings.max_refine_steps}")
    if not has_evaluator:
        raise InputError(
            "refine_steps",
            "the served model has no learned evaluator, whose log-probability refinement "
            "ascends: use 0",
        )
    if request.ranking == "heuristic":
        raise InputError(
            "refine_steps",
            "refinement ascends the learned evaluator's log-probability: rank by the evaluator "
            "(ranking 'evaluator' or unset), or use 0",
        )


def check_scene_points(points: np.ndarray, field: str, settings: ServiceSettings) -> np.ndarray:
    """(m, 3) finite scene points within the coordinate limit, 1 to settings.max_scene_points."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise InputError(field, f"must be a list of [x, y, z] triples, got shape {points.shape}")
    n = len(points)
    if n == 0:
        raise InputError(field, "no points: send at least one, or leave the field out")
    if n > settings.max_scene_points:
        raise InputError(
            field, f"{n} points, more than the maximum {settings.max_scene_points} scene points"
        )
    _check_finite_and_near(points, field, settings)
    return points


def check_constraints(request: GraspRequest) -> GraspConstraints:
    """The approach cone and the workspace box of the request, checked."""
    cone = request.approach_constraint
    return GraspConstraints(
        direction=check_approach(request),
        max_angle_deg=cone.max_angle_deg if cone is not None else 90.0,
        box=check_workspace(request),
    )


def check_approach(request: GraspRequest) -> np.ndarray | None:
    """The approach constraint's unit direction (base frame), None without one."""
    constraint = request.approach_constraint
    if constraint is None:
        return None
    d = np.asarray(constraint.direction, dtype=np.float64)
    if d.shape != (3,):
        raise InputError(
            "approach_constraint.direction", f"must be [x, y, z], got {len(d)} numbers"
        )
    norm = float(np.linalg.norm(d))
    if not norm > 1e-9:
        raise InputError("approach_constraint.direction", "must not be the zero vector")
    return d / norm


def check_workspace(request: GraspRequest) -> tuple[np.ndarray, np.ndarray] | None:
    """(min, max) corners of the workspace box (base frame), None without one."""
    box = request.workspace
    if box is None:
        return None
    for name in ("min", "max"):
        if len(getattr(box, name)) != 3:
            raise InputError(
                f"workspace.{name}", f"must be [x, y, z], got {len(getattr(box, name))} numbers"
            )
    low, high = np.asarray(box.min, dtype=np.float64), np.asarray(box.max, dtype=np.float64)
    if (low > high).any():
        raise InputError("workspace.max", f"below workspace.min on an axis: {box.max} < {box.min}")
    return low, high


def _points_array(points: list[list[float]], field: str) -> np.ndarray:
    # NumPy checks the rows' lengths (a ragged list does not convert): one pass in C instead of
    # one Python call per point, which cost ~0.1 s on a depth image's 280 000 scene points
    try:
        array = np.asarray(points, dtype=np.float64)
    except ValueError:
        array = None
    if array is None or (array.size and (array.ndim != 2 or array.shape[1] != 3)):
        raise InputError(field, "every point must be [x, y, z]")
    return array.reshape(-1, 3)


def check_table(
    table: TableOptions,
    settings: ServiceSettings,
    T_base_camera: np.ndarray,
    seed: int | None,
    scene: tuple[np.ndarray, str] | None = None,
) -> TablePlane | None:
    """The table plane in the base frame from the request's one way of giving it (height, plane
    or estimate), None for the lowest point of the cloud; InputError names what is wrong.
    scene: the request's checked scene points (camera frame) and their field, which `estimate`
    fits when no table points are given."""
    given = [name for name in ("height", "plane") if getattr(table, name) is not None]
    given += ["estimate"] if table.estimate else []
    if len(given) > 1:
        raise InputError(
            f"table.{given[1]}", f"give at most one of table.{' and table.'.join(given)}"
        )
    has_points = table.points is not None or table.points_b64 is not None
    if has_points and not table.estimate:
        raise InputError("table.points", "table points are used only with table.estimate: true")
    if table.height is not None:
        if abs(table.height) > settings.max_coordinate:
            raise InputError(
                "table.height", f"{table.height:g} m is beyond ±{settings.max_coordinate:g} m"
            )
        return TablePlane.horizontal(table.height)
    if table.plane is not None:
        return _checked_plane(table.plane.normal, table.plane.offset, settings)
    if not table.estimate:
        return None
    if table.points is not None and table.points_b64 is not None:
        raise InputError("table.points", "send one of table.points and table.points_b64")
    if table.points is not None:
        points, field = _points_array(table.points, "table.points"), "table.points"
    elif table.points_b64 is not None:
        points, field = _decode_b64(table.points_b64, "table.points_b64"), "table.points_b64"
    elif scene is not None:
        points, field = scene
        if len(points) < MIN_TABLE_POINTS:
            raise InputError(
                field,
                f"table.estimate fits these {len(points)} points, a table plane needs at least "
                f"{MIN_TABLE_POINTS}",
            )
    else:
        raise InputError(
            "table.estimate",
            "needs table.points or table.points_b64 (camera-frame table points), or scene "
            "points to fit the table to",
        )
    if scene is None or field != scene[1]:
        points = check_points(points, field, settings, min_points=MIN_TABLE_POINTS)
    rng = np.random.default_rng(seed)
    try:
        return fit_table_plane(transform_points(T_base_camera, points), rng)
    except NoPlaneError as none:
        raise InputError(field, f"no table plane in these points: {none}") from None


def _checked_plane(normal: list[float], offset: float, settings: ServiceSettings) -> TablePlane:
    if len(normal) != 3:
        raise InputError("table.plane.normal", f"must be [x, y, z], got {len(normal)} numbers")
    n = np.asarray(normal, dtype=np.float64)
    norm = float(np.linalg.norm(n))
    if abs(norm - 1.0) > settings.pose_tolerance:
        raise InputError(
            "table.plane.normal",
            f"must be a unit vector within {settings.pose_tolerance:g}; its norm is {norm:g}",
        )
    if abs(offset) > settings.max_coordinate:
        raise InputError(
            "table.plane.offset", f"{offset:g} m is beyond ±{settings.max_coordinate:g} m"
        )
    plane = TablePlane(n / norm, offset)
    if plane.tilt_deg > MAX_TABLE_TILT_DEG:
        raise InputError(
            "table.plane.normal",
            f"{plane.tilt_deg:.0f}° from the base frame's +z; a table faces up (within "
            f"{MAX_TABLE_TILT_DEG:g}°)",
        )
    return plane
