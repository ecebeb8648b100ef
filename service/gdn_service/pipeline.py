"""The service's pipeline: validate the request, then `gdn_inference.select.select_grasps`
(frames → preprocess → encode → denoise → guide → filter → rank), then the response in the base
frame. One `GraspPipeline` per process holds the model; requests share it.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np

from gdn_core import gripper
from gdn_core.finger_contacts import FingerContacts, finger_contacts
from gdn_core.frames import transform_points
from gdn_core.pose_refine import RefineSettings
from gdn_core.so3 import rotmat_to_quat
from gdn_inference.model import GraspModel
from gdn_inference.sampling import (
    DEFAULT_DDIM_STEPS,
    GuidanceSettings,
    SamplerSettings,
    service_sampler,
)
from gdn_inference.select import TableFilter, select_grasps
from gdn_service.schemas import (
    Counts,
    Grasp,
    GraspRequest,
    GraspResponse,
    ModelInfo,
    SamplerUsed,
    Timings,
)
from gdn_service.settings import ServiceSettings
from gdn_service.validate import (
    CheckedRequest,
    check_approach,
    check_request,
    check_workspace,
)


def _model_sha256(model: GraspModel) -> str:
    h = hashlib.sha256()
    # the graphs that serve: the encoder and the generator at its precision (int8: its twin)
    for file in (model.metadata["graphs"]["encoder"]["file"], model.generator_file):
        h.update((model.model_dir / file).read_bytes())
    return h.hexdigest()


def sampler_settings(request: GraspRequest, model_kind: str) -> SamplerSettings:
    """The request's sampler and guidance options as `gdn_inference.sampling` settings, with the
    service's defaults for what it leaves out (`sampling.service_sampler`)."""
    s, g = request.sampler, request.guidance
    guidance = (
        GuidanceSettings(
            inner_steps=g.inner_steps,
            extra_steps=g.steps_at_zero,
            max_translation=g.max_translation,
            max_rotation=math.radians(g.max_rotation_deg),
            margin=g.margin,
            # the table's term keeps the gripper the filter's clearance above it
            table_margin=request.table.margin,
        )
        if g.enabled
        else None
    )
    return service_sampler(
        model_kind,
        s.method,
        s.eta,
        s.temperature,
        s.steps if s.steps is not None else DEFAULT_DDIM_STEPS,
        guidance,
    )


class GraspPipeline:
    """The model and the settings; `run` serves one request."""

    def __init__(self, settings: ServiceSettings):
        self.settings = settings
        self.model = GraspModel(
            settings.model_dir,
            threads=settings.threads,
            providers=settings.providers,
            precision=settings.denoiser_precision,
        )
        self.model_info = ModelInfo(
            name=Path(settings.model_dir).name,
            version=self.model.metadata["training"].get("exported", "unknown"),
            sha256=_model_sha256(self.model),
        )

    def served_metadata(self) -> dict:
        """The model's metadata as GET /v1/model and GetModel answer it: the generator's, and
        under "evaluator" the learned evaluator's record (design, calibration, held-out
        figures) or None."""
        evaluator = self.model.evaluator
        return {**self.model.metadata, "evaluator": None if evaluator is None else evaluator.record}

    def served_limits(self) -> dict:
        """The settings as GET /v1/model and GetModel answer them ("limits"; no API keys), with
        "providers_in_use": each session's onnxruntime execution providers, and
        "denoiser_precision_in_use": the generator's ("auto" resolved: fp32 or int8)."""
        limits = self.settings.model_dump(mode="json", exclude={"api_keys"})
        limits["providers_in_use"] = self.model.providers_in_use
        limits["denoiser_precision_in_use"] = self.model.precision
        return limits

    @property
    def num_diffusion_steps(self) -> int | None:
        return None if self.model.schedule is None else self.model.schedule.num_steps

    def check(self, request: GraspRequest) -> CheckedRequest:
        return check_request(
            request,
            self.settings,
            self.num_diffusion_steps,
            self.model.kind,
            has_evaluator=self.model.evaluator is not None,
        )

    def _sampler_used(self, s: SamplerSettings) -> SamplerUsed:
        """What ran, defaults filled in: a request may leave eta and temperature out."""
        if self.num_diffusion_steps is None:  # a CVAE: one decoder pass, no denoising steps
            steps = 0
        else:
            steps = s.num_inference_steps if s.method == "ddim" else self.num_diffusion_steps
        return SamplerUsed(
            method=s.method,
            steps=steps,
            eta=s.eta if s.method == "ddim" else None,
            temperature=s.temperature,
        )

    def run(
        self, request: GraspRequest, between_stages: Callable[[str], None] | None = None
    ) -> GraspResponse:
        """The response to one request (InputError: a field that cannot be served). Both APIs
        call it. `between_stages(name)` runs after "validate", "preprocess" and "sample" and may
        raise to stop the work (gRPC: a deadline that has passed)."""
        t_start = time.perf_counter()
        # 1. validate
        checked = self.check(request)
        t_checked = time.perf_counter()
        if between_stages is not None:
            between_stages("validate")
        # 2.–8. frames, preprocess, encode, denoise, guide, filter, rank (gdn_inference.select),
        # then the request's approach and workspace constraints; again while fewer than
        # min_grasps survive (at most settings.max_sample_rounds rounds)
        sampler = sampler_settings(request, self.model.kind)
        options = request.table
        table = (
            TableFilter(checked.table_plane, options.margin, options.guide)
            if options.filter
            else None
        )
        direction, box = check_approach(request), check_workspace(request)
        refine = RefineSettings(steps=request.refine_steps) if request.refine_steps else None
        # a refinement step must keep the grasp in the approach cone and the workspace
        within = None
        if refine is not None and (direction is not None or box is not None):
            within = partial(_within_constraints, direction=direction, box=box, request=request)
        rng = np.random.default_rng(request.seed)
        rounds = self.settings.max_sample_rounds if request.min_grasps > 0 else 1
        kept_poses, kept_scores = [], []
        counts = dict.fromkeys(_REJECTIONS, 0)
        refined = 0
        seconds: dict[str, float] = {}
        ranking, done = None, 0
        while done < rounds:
            done += 1
            found = select_grasps(
                self.model,
                checked.points_camera,
                checked.T_base_camera,
                request.num_grasps,
                sampler,
                rng,
                table,
                remove_outliers=self.settings.remove_outliers,
                ranking_by=request.ranking,
                min_score=request.min_score,
                between_stages=between_stages,
                scene_camera=checked.scene_camera,
                refine=refine,
                refine_within=within,
            )
            ranking = found.ranking
            refined += found.refined
            for name, value in found.seconds.items():
                seconds[name] = seconds.get(name, 0.0) + value
            T = found.T_base_hand[found.order]
            ok_approach = _within_cone(T, direction, request)
            ok_box = ok_approach & _inside_box(T, box)
            counts["rejected_table"] += found.rejected_table
            counts["rejected_collision"] += found.rejected_collision
            counts["rejected_scene"] += found.rejected_scene
            counts["rejected_score"] += found.rejected_score
            counts["rejected_approach"] += int((~ok_approach).sum())
            counts["rejected_workspace"] += int((ok_approach & ~ok_box).sum())
            kept_poses.append(T[ok_box])
            kept_scores.append(found.scores[ok_box])
            if sum(len(k) for k in kept_scores) >= request.min_grasps:
                break
        poses, scores = np.concatenate(kept_poses), np.concatenate(kept_scores)
        best = np.argsort(-scores, kind="stable")[: request.top_k]  # one round: as ranked
        poses, scores = poses[best], scores[best]
        points_base = transform_points(checked.T_base_camera, checked.points_camera)
        contacts = finger_contacts(poses, points_base)
        grasps = [_grasp(poses[i], float(scores[i]), i + 1, contacts, i) for i in range(len(poses))]
        sampled = request.num_grasps * done
        ms, s = 1000.0, seconds
        return GraspResponse(
            grasps=grasps,
            counts=Counts(
                sampled=sampled, **counts, rounds=done, returned=len(grasps), refined=refined
            ),
            ranking=ranking,
            sampler=self._sampler_used(sampler),
            model=self.model_info,
            timings_ms=Timings(
                # validation counts with preprocessing, as before the split
                preprocess=ms * (t_checked - t_start + s["preprocess"]),
                encode=ms * s["encode"],
                denoise=ms * s["denoise"],
                guidance=ms * s["guidance"],
                filter=ms * s["filter"],
                refine=ms * s.get("refine", 0.0),
                total=ms * (time.perf_counter() - t_start),
            ),
            reason=_reason(len(grasps), request.min_grasps, sampled, done, counts),
        )


_REJECTIONS = (
    "rejected_table",
    "rejected_collision",
    "rejected_scene",
    "rejected_score",
    "rejected_approach",
    "rejected_workspace",
)
_WHY = {
    "rejected_table": "reached the table",
    "rejected_collision": "collided with the cloud",
    "rejected_scene": "collided with the scene",
    "rejected_score": "scored below min_score",
    "rejected_approach": "approached outside the approach_constraint",
    "rejected_workspace": "had their grasp centre outside the workspace",
}


def _within_cone(T: np.ndarray, direction: np.ndarray | None, request: GraspRequest) -> np.ndarray:
    """(n,) bool: the approach (hand +z) within max_angle_deg of direction (all True without)."""
    if direction is None:
        return np.ones(len(T), dtype=bool)
    cos = T[:, :3, 2] @ direction
    limit = math.cos(math.radians(request.approach_constraint.max_angle_deg))
    return cos >= limit - 1e-12


def _within_constraints(
    T: np.ndarray,
    direction: np.ndarray | None,
    box: tuple[np.ndarray, np.ndarray] | None,
    request: GraspRequest,
) -> np.ndarray:
    """(n,) bool: within the approach cone and the workspace box (base-frame poses (n, 4, 4))."""
    return _within_cone(T, direction, request) & _inside_box(T, box)


def _inside_box(T: np.ndarray, box: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(n,) bool: the grasp centre inside the box (all True without one)."""
    if box is None:
        return np.ones(len(T), dtype=bool)
    centres = T[:, :3, 3] + gripper.GRASP_CENTRE_Z * T[:, :3, 2]
    return np.all((centres >= box[0]) & (centres <= box[1]), axis=1)


def _reason(
    returned: int, min_grasps: int, sampled: int, rounds: int, counts: dict[str, int]
) -> str | None:
    """Why no grasp, or fewer than min_grasps, is returned; None when enough are."""
    if returned > 0 and returned >= min_grasps:
        return None
    head = "no grasp survived"
    if returned:
        head = f"only {returned} grasps survived, fewer than min_grasps ({min_grasps})"
    why = [f"{counts[k]} {_WHY[k]}" for k in _REJECTIONS if counts[k]]
    rounds_text = f"in {rounds} round{'s' if rounds > 1 else ''}"
    return f"{head}: of {sampled} sampled {rounds_text}, " + (", ".join(why) or "none rejected")


def _grasp(
    T_base_hand: np.ndarray, score: float, rank: int, contacts: FingerContacts, i: int
) -> Grasp:
    approach = T_base_hand[:3, 2]
    found = bool(contacts.found[i])
    return Grasp(
        pose=T_base_hand.tolist(),
        position=T_base_hand[:3, 3].tolist(),
        quaternion=rotmat_to_quat(T_base_hand[:3, :3]).tolist(),
        width=float(contacts.width[i]),
        approach=approach.tolist(),
        grasp_centre=(T_base_hand[:3, 3] + gripper.GRASP_CENTRE_Z * approach).tolist(),
        contact_points=[contacts.left[i].tolist(), contacts.right[i].tolist()] if found else None,
        score=score,
        rank=rank,
    )
