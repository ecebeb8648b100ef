"""The service's pipeline: validate the request, then `gdn_inference.select.select_grasps`
(frames → preprocess → encode → denoise → guide → filter → rank), then the response in the base
frame. One `GraspPipeline` per process holds the model; requests share it.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from gdn_core import defaults, gripper
from gdn_core.finger_contacts import FingerContacts, finger_contacts
from gdn_core.frames import transform_points
from gdn_core.pose_refine import RefineSettings
from gdn_core.so3 import rotmat_to_quat
from gdn_inference.cleaning import CleaningSettings
from gdn_inference.model import GraspModel
from gdn_inference.sampling import (
    BARE_POINTS_STEP,
    EvaluatorGuidance,
    GuidanceSettings,
    SamplerSettings,
    never_stop,
    service_sampler,
)
from gdn_inference.select import (
    Observation,
    Selection,
    SelectionSettings,
    StageSeconds,
    TableFilter,
    select_grasps,
)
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
    GraspConstraints,
    check_request,
    evaluator_steps,
)


def _model_sha256(model: GraspModel) -> str:
    h = hashlib.sha256()
    # the graphs that serve: the encoder and the generator at its precision (int8: its twin)
    for file in (model.metadata["graphs"]["encoder"]["file"], model.generator_file):
        h.update((model.model_dir / file).read_bytes())
    return h.hexdigest()


def sampler_settings(
    request: GraspRequest, model_kind: str, has_evaluator: bool
) -> SamplerSettings:
    """The request's sampler and guidance options as `gdn_inference.sampling` settings, with the
    service's defaults for what it leaves out (`sampling.service_sampler`; the evaluator's
    guidance where the model has an evaluator)."""
    s, g = request.sampler, request.guidance
    steps_up = evaluator_steps(request, has_evaluator)
    guidance = (
        GuidanceSettings(
            inner_steps=g.inner_steps,
            extra_steps=g.steps_at_zero,
            step=replace(
                BARE_POINTS_STEP,
                max_translation=g.max_translation,
                max_rotation=math.radians(g.max_rotation_deg),
                margin=g.margin,
                # the table's term keeps the gripper the filter's clearance above it
                table_margin=request.table.margin,
            ),
            table=request.table.guide,
            evaluator=EvaluatorGuidance(calls=steps_up) if steps_up else None,
        )
        if g.enabled
        else None
    )
    return service_sampler(
        model_kind,
        s.method,
        s.eta,
        s.temperature,
        s.steps if s.steps is not None else defaults.DDIM_STEPS,
        guidance,
    )


def cleaning_settings(request: GraspRequest, remove_outliers: bool) -> CleaningSettings:
    """The request's cleaning options as `gdn_inference.cleaning` settings; outliers: the
    request's choice, else the service's GDN_REMOVE_OUTLIERS."""
    c = request.cleaning
    return CleaningSettings(
        table_band=c.table_band if c.table else None,
        outliers=remove_outliers if c.outliers is None else c.outliers,
        part_size=c.part_size if c.detached else None,
        min_part_fraction=c.min_part_fraction,
    )


def selection_settings(
    checked: CheckedRequest, model_kind: str, has_evaluator: bool, remove_outliers: bool
) -> SelectionSettings:
    """The checked request as `select_grasps`' settings: its sampler, table filter, cleaning,
    ranking and refinement; a refinement step keeps the grasp in the request's approach cone
    and workspace."""
    request = checked.request
    options = request.table
    refine = RefineSettings(steps=request.refine_steps) if request.refine_steps else None
    return SelectionSettings(
        num_grasps=request.num_grasps,
        sampler=sampler_settings(request, model_kind, has_evaluator),
        table=TableFilter(checked.table_plane, options.margin) if options.filter else None,
        cleaning=cleaning_settings(request, remove_outliers),
        ranking=request.ranking,
        min_score=request.min_score,
        refine=refine,
        refine_within=checked.constraints if refine and checked.constraints.any else None,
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
        self, request: GraspRequest, between_stages: Callable[[str], None] = never_stop
    ) -> GraspResponse:
        """The response to one request (InputError: a field that cannot be served). Both APIs
        call it. `between_stages(name)` runs after "validate", "preprocess" and "sample" and
        before each denoiser call, and may raise to stop the work (a deadline, a client that
        left)."""
        t_start = time.perf_counter()
        # 1. validate
        checked = self.check(request)
        validate_s = time.perf_counter() - t_start
        between_stages("validate")
        # 2.–8. frames, preprocess, encode, denoise, guide, filter, rank (gdn_inference.select),
        # then the request's approach and workspace constraints; again while fewer than
        # min_grasps survive (at most settings.max_sample_rounds rounds)
        kept = self.sample_rounds(checked, between_stages)
        # 9. the best top_k of every round, with their finger contacts
        best = np.argsort(-kept.scores, kind="stable")[: request.top_k]  # one round: as ranked
        poses, scores = kept.poses[best], kept.scores[best]
        points_base = transform_points(checked.T_base_camera, checked.points_camera)
        contacts = finger_contacts(poses, points_base)
        grasps = [_grasp(poses[i], float(scores[i]), i + 1, contacts, i) for i in range(len(poses))]
        sampled = request.num_grasps * kept.rounds
        return GraspResponse(
            grasps=grasps,
            counts=Counts(
                sampled=sampled,
                cloud_points=len(checked.points_camera),
                removed_edge_points=checked.removed_edges,
                removed_eroded_points=checked.removed_eroded,
                target_points=checked.target_points,
                **kept.counts,
                rounds=kept.rounds,
                returned=len(grasps),
                refined=kept.refined,
            ),
            ranking=kept.ranking,
            sampler=self._sampler_used(kept.settings.sampler),
            model=self.model_info,
            timings_ms=_timings_ms(kept.seconds, validate_s, time.perf_counter() - t_start),
            reason=_reason(len(grasps), request.min_grasps, sampled, kept.rounds, kept.counts),
        )

    def sample_rounds(
        self, checked: CheckedRequest, between_stages: Callable[[str], None] = never_stop
    ) -> KeptGrasps:
        """`select_grasps` once, or (with min_grasps) again with the same generator while fewer
        than min_grasps grasps pass the request's constraints, at most max_sample_rounds."""
        request = checked.request
        settings = selection_settings(
            checked,
            self.model.kind,
            self.model.evaluator is not None,
            self.settings.remove_outliers,
        )
        observation = Observation(
            checked.points_camera, checked.T_base_camera, checked.scene_camera
        )
        rng = np.random.default_rng(request.seed)
        most = self.settings.max_sample_rounds if request.min_grasps > 0 else 1
        kept = KeptGrasps(settings)
        while kept.rounds < most:
            found = select_grasps(self.model, observation, settings, rng, between_stages)
            kept.add(found, checked.constraints)
            if len(kept.scores) >= request.min_grasps:
                break
        return kept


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


class KeptGrasps:
    """The grasps of every sampling round that passed the request's constraints (base frame,
    each round's ranked order), with what each filter rejected, the rounds run, the grasps
    refined and the stages' seconds, summed."""

    def __init__(self, settings: SelectionSettings):
        self.settings = settings
        self.poses = np.empty((0, 4, 4))
        self.scores = np.empty(0)
        self.counts = dict.fromkeys(_REJECTIONS, 0)
        self.rounds = 0
        self.refined = 0
        self.ranking = "heuristic"
        self.seconds = StageSeconds()

    def add(self, found: Selection, constraints: GraspConstraints) -> None:
        """One round's selection; its ranked grasps outside the approach cone or the
        workspace are counted and dropped."""
        T = found.T_base_hand[found.order]
        ok_approach = constraints.within_cone(T)
        ok_box = ok_approach & constraints.inside_box(T)
        for name in ("rejected_table", "rejected_collision", "rejected_scene", "rejected_score"):
            self.counts[name] += getattr(found, name)
        self.counts["rejected_approach"] += int((~ok_approach).sum())
        self.counts["rejected_workspace"] += int((ok_approach & ~ok_box).sum())
        self.poses = np.concatenate([self.poses, T[ok_box]])
        self.scores = np.concatenate([self.scores, found.scores[ok_box]])
        self.rounds += 1
        self.refined += found.refined
        self.ranking = found.ranking
        self.seconds = self.seconds + found.seconds
        if found.cleaned is not None:  # the same cloud each round: its cleaning's counts once
            self.counts.update(
                removed_table_points=found.cleaned.removed_table,
                removed_outlier_points=found.cleaned.removed_outliers,
                removed_detached_points=found.cleaned.removed_detached,
            )


def _timings_ms(seconds: StageSeconds, validate_s: float, total_s: float) -> Timings:
    """The stages' times in milliseconds; validation counts with preprocessing."""
    ms = 1000.0
    return Timings(
        preprocess=ms * (validate_s + seconds.preprocess),
        encode=ms * seconds.encode,
        denoise=ms * seconds.denoise,
        guidance=ms * seconds.guidance,
        filter=ms * seconds.filter,
        refine=ms * seconds.refine,
        clean=ms * seconds.clean,
        total=ms * total_s,
    )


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
