"""The grasp pipeline, top-down: validate → frames → preprocess → encode → denoise → guide →
filter → rank → base frame. One `GraspPipeline` per process holds the model; requests share it.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np

from gdn_core import frames, gripper
from gdn_core.pointcloud import remove_statistical_outliers
from gdn_core.so3 import rotmat_to_quat
from gdn_service import filters, ranking
from gdn_service.model import GraspModel
from gdn_service.sampling import GuidanceSettings, SamplerSettings, sample_grasps, service_sampler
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
from gdn_service.validate import CheckedRequest, check_request

OUTLIER_NEIGHBOURS = 16
OUTLIER_STD_RATIO = 2.5


def _model_sha256(model: GraspModel) -> str:
    h = hashlib.sha256()
    for graph in ("encoder", "generator"):
        h.update((model.model_dir / model.metadata["graphs"][graph]["file"]).read_bytes())
    return h.hexdigest()


def sampler_settings(request: GraspRequest, model_kind: str) -> SamplerSettings:
    """The request's sampler and guidance options as `gdn_service.sampling` settings, with the
    service's defaults for what it leaves out (`sampling.service_sampler`)."""
    s, g = request.sampler, request.guidance
    guidance = (
        GuidanceSettings(
            inner_steps=g.inner_steps,
            extra_steps=g.steps_at_zero,
            max_translation=g.max_translation,
            max_rotation=math.radians(g.max_rotation_deg),
            margin=g.margin,
        )
        if g.enabled
        else None
    )
    return service_sampler(
        model_kind,
        s.method,
        s.eta,
        s.temperature,
        s.steps if s.steps is not None else 10,
        guidance,
    )


class GraspPipeline:
    """The model and the settings; `run` serves one request."""

    def __init__(self, settings: ServiceSettings):
        self.settings = settings
        self.model = GraspModel(settings.model_dir, threads=settings.threads)
        self.model_info = ModelInfo(
            name=Path(settings.model_dir).name,
            version=self.model.metadata["training"].get("exported", "unknown"),
            sha256=_model_sha256(self.model),
        )

    @property
    def num_diffusion_steps(self) -> int | None:
        return None if self.model.schedule is None else self.model.schedule.num_steps

    def check(self, request: GraspRequest) -> CheckedRequest:
        return check_request(request, self.settings, self.num_diffusion_steps, self.model.kind)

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

    def run(self, request: GraspRequest) -> GraspResponse:
        t_start = time.perf_counter()
        # 1. validate
        checked = self.check(request)
        # 2. frames: the camera's cloud, the base frame, the model frame (as in training)
        points_camera = checked.points_camera
        if self.settings.remove_outliers and len(points_camera) > OUTLIER_NEIGHBOURS:
            keep = remove_statistical_outliers(points_camera, OUTLIER_NEIGHBOURS, OUTLIER_STD_RATIO)
            points_camera = points_camera[keep]
        # 3. preprocess: voxel + farthest-point downsampling to the model's point count
        cloud_camera = self.model.preprocess(points_camera)
        points_model, T_camera_model = frames.points_camera_to_model(
            cloud_camera, checked.T_base_camera
        )
        T_base_model = checked.T_base_camera @ T_camera_model
        t_pre = time.perf_counter()
        # 4.–5. encode, denoise, guide
        stage: dict[str, float] = {}
        rng = np.random.default_rng(request.seed)
        sampler = sampler_settings(request, self.model.kind)
        T_model_hand = sample_grasps(
            self.model, points_model, request.num_grasps, sampler, rng, stage
        )
        t_sampled = time.perf_counter()
        # 6. table filter, in the base frame
        T_base_hand = T_base_model @ T_model_hand
        keep = np.ones(len(T_base_hand), dtype=bool)
        rejected_table = 0
        if request.table.filter:
            points_base = frames.transform_points(checked.T_base_camera, points_camera)
            height = (
                request.table.height
                if request.table.height is not None
                else filters.estimate_table_height(points_base)
            )
            keep = filters.above_table(T_base_hand, height, request.table.margin)
            rejected_table = int((~keep).sum())
        # 7. collision filter against the observed points
        clear = filters.clear_of_cloud(T_model_hand[keep], points_model)
        rejected_collision = int((~clear).sum())
        survivors = np.flatnonzero(keep)[clear]
        # 8. rank
        scores = ranking.score_grasps(T_model_hand[survivors], points_model)
        order = np.argsort(-scores, kind="stable")[: request.top_k]
        chosen, chosen_scores = survivors[order], scores[order]
        t_end = time.perf_counter()
        grasps = [
            _grasp(T_base_hand[k], float(sc), rank)
            for rank, (k, sc) in enumerate(zip(chosen, chosen_scores, strict=True), 1)
        ]
        ms = 1000.0
        return GraspResponse(
            grasps=grasps,
            counts=Counts(
                sampled=request.num_grasps,
                rejected_table=rejected_table,
                rejected_collision=rejected_collision,
                returned=len(grasps),
            ),
            sampler=self._sampler_used(sampler),
            model=self.model_info,
            timings_ms=Timings(
                preprocess=ms * (t_pre - t_start),
                encode=ms * stage["encode"],
                denoise=ms * stage["denoise"],
                guidance=ms * stage["guidance"],
                filter=ms * (t_end - t_sampled),
                total=ms * (t_end - t_start),
            ),
        )


def _grasp(T_base_hand: np.ndarray, score: float, rank: int) -> Grasp:
    return Grasp(
        pose=T_base_hand.tolist(),
        position=T_base_hand[:3, 3].tolist(),
        quaternion=rotmat_to_quat(T_base_hand[:3, :3]).tolist(),
        width=gripper.OPEN_WIDTH,
        score=score,
        rank=rank,
    )
