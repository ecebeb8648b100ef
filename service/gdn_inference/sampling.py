"""Grasp sampling around an exported model: DDPM / DDIM in NumPy, collision-cost guidance.

For one model-frame cloud (`gdn_core.frames.model_frame_from_points`):
1. `ModelView.encode`: encode the cloud once (z_p); the generator repeats it for every grasp;
2. `sample_grasps`: denoise from the prior with DDPM (low temperature α) or DDIM (the
   schedulers of `gdn_core.diffusion`, configured by `SamplerSettings.scheduler`), or, for the
   baselines, Euclidean diffusion on [t, 6D] or the CVAE's decoder;
3. guide (GDN only, optional): at each step the posterior mean takes M clipped gradient steps on
   the gripper-vs-cloud sphere cost (`gdn_core.guidance`), and K extra steps at i = 0 (the
   denoiser at i = 1 predicting the start, then M guidance steps) follow; with
   `EvaluatorGuidance`, the poses of the loop's last guidance calls first take one step up the
   learned evaluator's log P(success) (finite differences, one evaluator call a step);
4. return T_model_hand in metres, with the time each part took (`Samples`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from gdn_core import defaults, diffusion, diffusion_euclidean, guidance, pose_refine
from gdn_core.frames import rt_to_matrix
from gdn_core.grasp_codec import pose_to_rotmat_input, sixd_vector_to_pose
from gdn_core.logistic import sigmoid
from gdn_core.schedule import DiffusionSchedule
from gdn_core.table import TABLE_MARGIN, TablePlane
from gdn_inference.model import GraspModel

METHODS = ("ddim", "ddpm")

# Guidance's cost on bare points, no margin: the gripper's spheres already reach 4.6 mm into the
# closing region (fingers) and up to 16 mm past the hand, so at a radius and margin of 5 mm most
# physics-successful grasps would already cost > 0 (MODEL.md); guidance should move only those
# that touch the cloud as the service's collision filter sees it.
BARE_POINTS_STEP = guidance.GuidanceStep(
    step_size=0.01, cloud_radius=0.0, margin=defaults.GUIDANCE_MARGIN
)


DIFFERENCES = ("central", "forward")


@dataclass(frozen=True)
class EvaluatorGuidance:
    """Guidance by the learned evaluator (issue 32, lever 3): at each of the sampling loop's
    last `calls` guidance calls (the K extra steps at i = 0 come last: calls ≤ K guides only
    those), before the collision cost's M steps, the pose takes one step up the evaluator's
    log P(success).

    The gradient over the hand-frame tangent (δc, ω) comes from finite differences of
    `fd_translation` (m) and `fd_rotation` (rad) in one evaluator call (`gdn_core.pose_refine`):
    "central", the grasps and their 12 perturbed copies (13 n rows), or "forward", 6 copies
    (7 n rows, about half the cost). The step is the trust region's steepest-ascent direction,
    at most `max_translation` of the grasp centre and `max_rotation` about it, scaled by 1 − P:
    ∂ log σ(z) / ∂z = 1 − σ(z), so a grasp the evaluator already trusts barely moves and one it
    does not moves the whole step. The late poses are close to clean grasps (ᾱ ≥ 0.95 at
    i ≤ 13), what the evaluator was trained on."""

    calls: int = defaults.EVALUATOR_GUIDANCE_STEPS
    max_translation: float = defaults.EVALUATOR_GUIDANCE_MAX_TRANSLATION
    max_rotation: float = defaults.EVALUATOR_GUIDANCE_MAX_ROTATION
    differences: str = defaults.EVALUATOR_GUIDANCE_DIFFERENCES
    fd_translation: float = 0.002
    fd_rotation: float = math.radians(2.0)

    def __post_init__(self) -> None:
        if self.calls < 1:
            raise ValueError(f"calls must be ≥ 1, got {self.calls}")
        if self.differences not in DIFFERENCES:
            raise ValueError(f"differences must be one of {DIFFERENCES}, got {self.differences!r}")
        # the trust region and the stencil: positive and finite (RefineSettings checks)
        self.trust_region()

    def trust_region(self) -> pose_refine.RefineSettings:
        """The step's bounds and stencil as `gdn_core.pose_refine` takes them."""
        return pose_refine.RefineSettings(
            steps=1,
            max_translation=self.max_translation,
            max_rotation=self.max_rotation,
            fd_translation=self.fd_translation,
            fd_rotation=self.fd_rotation,
        )

    def gradient(
        self, objective: pose_refine.Objective, T_frame_hand: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(f (n,), ∂f/∂ξ (n, 6)) at grasps (n, 4, 4) by this guidance's differences."""
        fd = (
            pose_refine.finite_difference_gradient
            if self.differences == "central"
            else pose_refine.forward_difference_gradient
        )
        return fd(objective, T_frame_hand, self.fd_translation, self.fd_rotation)


@dataclass(frozen=True)
class GuidanceSettings:
    """The paper's collision-cost guidance: M inner steps per denoising step, K extra at i = 0,
    each a `guidance.GuidanceStep` (λ in metres or radians per unit of gradient, the clipping
    bounds, the cost's radius and margin, the table term's clearance). table: where the view
    has a table plane, its half-space cost joins the cloud's, so grasps are pushed off it."""

    inner_steps: int = 1  # M
    extra_steps: int = 0  # K
    step: guidance.GuidanceStep = BARE_POINTS_STEP
    table: bool = True
    evaluator: EvaluatorGuidance | None = None

    def __post_init__(self) -> None:
        if self.inner_steps < 0 or self.extra_steps < 0:
            raise ValueError(f"inner_steps and extra_steps must be ≥ 0, got {self}")


@dataclass(frozen=True)
class SamplerSettings:
    """How to sample: deterministic DDIM(10, quadratic) by default (the service's own defaults
    are `service_sampler`'s)."""

    method: str = "ddim"
    num_inference_steps: int = defaults.DDIM_STEPS  # DDIM only
    timesteps: str = "quadratic"  # DDIM only
    eta: float = 0.0  # DDIM only
    temperature: float = 1.0  # low-temperature α: DDPM's, and DDIM's when eta > 0
    clip_t0: float = 1.0  # bound of the predicted normalised translation
    guidance: GuidanceSettings | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")

    def scheduler(
        self, schedule: DiffusionSchedule
    ) -> diffusion.DDPMScheduler | diffusion.DDIMScheduler:
        """The SO(3) × R³ scheduler these settings configure over a model's schedule."""
        if self.method == "ddpm":
            return diffusion.DDPMScheduler(schedule, self.temperature, "start", self.clip_t0)
        return diffusion.DDIMScheduler(
            schedule,
            self.num_inference_steps,
            self.timesteps,
            self.eta,
            self.temperature,
            self.clip_t0,
        )


def service_sampler(
    model_kind: str,
    method: str = "ddim",
    eta: float | None = None,
    temperature: float | None = None,
    num_inference_steps: int = defaults.DDIM_STEPS,
    guidance: GuidanceSettings | None = None,
) -> SamplerSettings:
    """The service's sampler for a model kind: η and α where given, else the service defaults."""
    if eta is None:
        eta = defaults.DDIM_ETA if model_kind == "gdn" and method == "ddim" else 0.0
    if temperature is None:
        temperature = defaults.DDIM_TEMPERATURE if method == "ddim" else defaults.DDPM_TEMPERATURE
    return SamplerSettings(
        method=method,
        num_inference_steps=num_inference_steps,
        eta=eta,
        temperature=temperature,
        guidance=guidance,
    )


def service_guidance(
    table_margin: float = TABLE_MARGIN, table: bool = True, evaluator: bool = False
) -> GuidanceSettings:
    """The service's guidance for a request that leaves its options out: K = 3, M = 2, the step
    bounds of `gdn_core.guidance`, no margin, (where a table is given and `table`) the table's
    term at `table_margin`, the request's `table.margin` (default `TABLE_MARGIN`), and with
    `evaluator` (a model folder with an evaluator: the service's default) the evaluator's
    guidance at its defaults (`EvaluatorGuidance`)."""
    return GuidanceSettings(
        inner_steps=defaults.GUIDANCE_INNER_STEPS,
        extra_steps=defaults.GUIDANCE_EXTRA_STEPS,
        step=replace(BARE_POINTS_STEP, table_margin=table_margin),
        table=table,
        evaluator=EvaluatorGuidance() if evaluator else None,
    )


def sampler_mismatch(
    model_kind: str,
    guided: bool,
    method: str,
    eta: float | None,
    evaluator_guided: bool = False,
    has_evaluator: bool = True,
) -> tuple[str, str] | None:
    """(field, reason) when a model of `model_kind` cannot run the sampler, else None: collision
    guidance needs GDN's SO(3) × R³ poses, the evaluator's guidance an evaluator beside the
    model, and GDN-Euclidean's DDIM is deterministic. The service answers it as a 422 naming
    the field, `sample_grasps` as a ValueError."""
    if guided and model_kind != "gdn":
        return (
            "guidance.enabled",
            f"collision guidance needs a GDN model; this service runs a {model_kind} model",
        )
    if evaluator_guided and not has_evaluator:
        return (
            "guidance.evaluator_steps",
            "the evaluator's guidance needs the learned evaluator; this model folder has none",
        )
    if model_kind == "euclidean" and method == "ddim" and eta:
        return "sampler.eta", "GDN-Euclidean samples DDIM deterministically: use 0"
    return None


@dataclass(frozen=True)
class ModelView:
    """One cloud as the sampler, the filters and the ranking see it, in the model frame.

    points: (P, 3) the preprocessed cloud, metres. cloud: its `guidance.PreparedCloud`, built
    once and shared by guidance, the collision filter and the ranking. z_p: (1, D) its latent
    (`GraspModel.encode_view`, with the table where the model sees one). table: the table plane
    in the model frame, or None. scene: the surroundings (other objects, the table) in the model
    frame, or None: guidance pushes grasps off them too (GDN only). encode_s: the encoder's time.
    """

    points: np.ndarray
    cloud: guidance.PreparedCloud
    z_p: np.ndarray
    table: TablePlane | None = None
    scene: guidance.PreparedCloud | None = None
    encode_s: float = 0.0

    @classmethod
    def encode(
        cls,
        model: GraspModel,
        points_model: np.ndarray,
        table: TablePlane | None = None,
        scene: guidance.PreparedCloud | None = None,
    ) -> ModelView:
        """Encode the model-frame cloud (P, 3) once, with the table plane (model frame)."""
        cloud = guidance.PreparedCloud(points_model)
        start = time.perf_counter()
        z_p = model.encode_view(points_model, table)
        return cls(points_model, cloud, z_p, table, scene, time.perf_counter() - start)


@dataclass(frozen=True)
class Samples:
    """What `sample_grasps` drew: T_model_hand (n, 4, 4) in metres, and the seconds spent
    denoising (the denoiser calls and the updates around them) and guiding."""

    T_model_hand: np.ndarray
    denoise_s: float
    guidance_s: float


def never_stop(stage: str) -> None:
    """A `between_steps` (or `between_stages`) check that lets the work go on."""


def sample_grasps(
    model: GraspModel,
    view: ModelView,
    num_grasps: int,
    settings: SamplerSettings,
    rng: np.random.Generator,
    between_steps: Callable[[str], None] = never_stop,
) -> Samples:
    """Sample n = num_grasps ≥ 1 grasps for one encoded view; settings.guidance applies to GDN
    models only; rng drives the prior and the noise. `between_steps` is called with "denoise
    step i" before each denoiser call; it may raise to stop the work (the service's deadline,
    a client that left)."""
    if num_grasps < 1:
        raise ValueError(f"num_grasps must be ≥ 1, got {num_grasps}")
    g = settings.guidance
    mismatch = sampler_mismatch(
        model.kind,
        g is not None,
        settings.method,
        settings.eta,
        evaluator_guided=g is not None and g.evaluator is not None,
        has_evaluator=model.evaluator is not None,
    )
    if mismatch is not None:
        raise ValueError(f"{mismatch[0]}: {mismatch[1]}")
    start = time.perf_counter()
    guided = _TimedGuide(model, view, settings.guidance)
    # 1. denoise (and guide) from the prior; the generator broadcasts the (1, D) z_p
    if model.kind == "cvae":
        latent = rng.standard_normal((num_grasps, model.latent_dim))
        between_steps("denoise step 1")
        t, R = sixd_vector_to_pose(model.decode(latent, view.z_p))
    elif model.kind == "euclidean":
        t, R = _sample_euclidean(model, view.z_p, num_grasps, settings, rng, between_steps)
    else:
        t, R = _sample_gdn(model, view.z_p, num_grasps, settings, rng, guided, between_steps)
    spent = time.perf_counter() - start
    # 2. metres
    T_model_hand = rt_to_matrix(t * model.translation_scale, R)
    return Samples(T_model_hand, spent - guided.seconds, guided.seconds)


class _TimedGuide:
    """The diffusion loop's guide hook: where asked, one step up the evaluator's log P(success)
    (`EvaluatorGuidance`), then M clipped steps on the collision cost (the view's cloud, its
    table where settings.table, its scene), on the metric pose, back to normalised; `seconds`
    accumulates."""

    def __init__(self, model: GraspModel, view: ModelView, g: GuidanceSettings | None):
        self.settings = g
        self.scale = model.translation_scale
        self.view = view
        self.table = view.table if g is not None and g.table else None
        self.evaluator = model.evaluator if g is not None and g.evaluator is not None else None
        self.seconds = 0.0
        # the loop's guidance calls still to come (`expect`); the evaluator guides the last ones
        self.calls_left = 0

    @property
    def active(self) -> bool:
        g = self.settings
        return g is not None and (g.inner_steps > 0 or g.evaluator is not None)

    def expect(self, calls: int) -> None:
        """The loop will call this hook `calls` more times."""
        self.calls_left = calls

    def __call__(
        self, t_mean: np.ndarray, R_mean: np.ndarray, i: int, variance: float
    ) -> tuple[np.ndarray, np.ndarray]:
        start = time.perf_counter()
        g = self.settings
        T = rt_to_matrix(t_mean * self.scale, R_mean)
        if g.evaluator is not None and self.calls_left <= g.evaluator.calls:
            T = self._up_the_evaluator(T, g.evaluator)
        self.calls_left -= 1
        # The paper scales λ by 1/Σ_i and the shift by Σ_i: they cancel (gdn_core.guidance).
        if g.inner_steps > 0:
            T = guidance.guide_poses(
                T, self.view.cloud, g.inner_steps, g.step, table=self.table, scene=self.view.scene
            )
        self.seconds += time.perf_counter() - start
        return T[:, :3, 3] / self.scale, T[:, :3, :3]

    def _up_the_evaluator(self, T_model_hand: np.ndarray, e: EvaluatorGuidance) -> np.ndarray:
        """(n, 4, 4) the poses moved one step up log P(success), (1 − P) of the trust region."""
        evaluator, view = self.evaluator, self.view
        region = e.trust_region()

        def logits(T: np.ndarray) -> np.ndarray:
            return evaluator.logits(T, view.points, view.z_p, view.table)

        logit, grad = e.gradient(logits, T_model_hand)
        doubt = 1.0 - sigmoid(evaluator.a * logit + evaluator.b)
        return pose_refine.perturb(T_model_hand, pose_refine.ascent_step(grad, doubt, region))


def _sample_gdn(
    model: GraspModel,
    z_p: np.ndarray,
    num_grasps: int,
    settings: SamplerSettings,
    rng: np.random.Generator,
    guide: _TimedGuide,
    check: Callable[[str], None],
) -> tuple[np.ndarray, np.ndarray]:
    """GDN on SO(3) × R³, guided when settings.guidance asks; `check` runs before each
    denoiser call. → (t / scale (n, 3), R (n, 3, 3))."""
    schedule = model.schedule

    def eps_fn(t: np.ndarray, R: np.ndarray, i: int) -> np.ndarray:
        check(f"denoise step {i}")
        return model.predict_noise(pose_to_rotmat_input(t, R), i, z_p)

    hook = guide if guide.active else None
    scheduler = settings.scheduler(schedule)
    extra_steps = settings.guidance.extra_steps if settings.guidance is not None else 0
    guide.expect(scheduler.jumps + extra_steps)
    t, R = diffusion.sample_prior(num_grasps, rng)
    t, R = scheduler.sample(eps_fn, t, R, rng, hook)
    # K extra steps at i = 0: the start predicted at i = 1, guided again (if M > 0)
    for _ in range(extra_steps):
        eps = diffusion.clip_start_translation(t, eps_fn(t, R, 1), 1, schedule, settings.clip_t0)
        t, R = diffusion.predict_start(t, R, eps, 1, schedule)
        if hook is not None:
            t, R = hook(t, R, 0, 0.0)
    return t, R


def _sample_euclidean(
    model: GraspModel,
    z_p: np.ndarray,
    num_grasps: int,
    settings: SamplerSettings,
    rng: np.random.Generator,
    check: Callable[[str], None],
) -> tuple[np.ndarray, np.ndarray]:
    """GDN-Euclidean: diffusion on [t / scale, 6D], Gram–Schmidt at the end → (t / scale, R)."""

    def eps_fn(x: np.ndarray, i: int) -> np.ndarray:
        check(f"denoise step {i}")
        return model.predict_noise(x, i, z_p)

    x = rng.standard_normal((num_grasps, 9))
    # x̂_0's translation is clipped like GDN's; the 6D part is not: Gram–Schmidt ignores its
    # scale, and clipping it to a box would saturate both columns into the same corner.
    bound = np.array([settings.clip_t0] * 3 + [np.inf] * 6)
    if settings.method == "ddpm":
        x = diffusion_euclidean.sample_ddpm(
            eps_fn, x, rng, model.schedule, settings.temperature, bound
        )
    else:
        x = diffusion_euclidean.sample_ddim(
            eps_fn, x, model.schedule, settings.num_inference_steps, settings.timesteps, bound
        )
    return sixd_vector_to_pose(x)


def describe(settings: SamplerSettings) -> str:
    """A short human-readable name, e.g. 'DDIM(10, quadratic) + guidance K=3 M=2'."""
    if settings.method == "ddim":
        name = f"DDIM({settings.num_inference_steps}, {settings.timesteps})"
        if settings.eta > 0.0:
            name += f" η={settings.eta:g} α={settings.temperature:g}"
    else:
        name = f"DDPM(α={settings.temperature:g})"
    g = settings.guidance
    if g is not None and g.inner_steps > 0:
        name += f" + guidance K={g.extra_steps} M={g.inner_steps}"
    if g is not None and g.evaluator is not None:
        name += f" + {describe_evaluator_guidance(g.evaluator)}"
    return name


def describe_evaluator_guidance(e: EvaluatorGuidance) -> str:
    """e.g. 'evaluator ×3 5mm 5° central'."""
    return (
        f"evaluator ×{e.calls} {e.max_translation * 1000:g}mm"
        f" {math.degrees(e.max_rotation):g}° {e.differences}"
    )
