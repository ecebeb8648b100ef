"""Service configuration from environment variables (prefix `GDN_`), e.g. `GDN_MODEL_DIR`.

Every limit the service enforces is here, explicit and configurable; `GET /v1/model` echoes them.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from gdn_inference.runtime import SERVICE_PRECISION

# The shipped model, relative to the repository root (or wherever GDN_MODEL_DIR points).
DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[2] / "models" / "gdn-default"


def _lower(value: Any) -> Any:
    return value.strip().lower() if isinstance(value, str) else value


def _port_or_off(value: Any) -> Any:
    """ "off" (or "none", "") is port 0: the server is not started."""
    if isinstance(value, str) and value.strip().lower() in ("off", "none", ""):
        return 0
    return value


# gdn_inference.runtime.PRECISIONS
Precision = Annotated[Literal["auto", "fp32", "int8"], BeforeValidator(_lower)]


class ServiceSettings(BaseSettings):
    """Environment: GDN_MODEL_DIR, GDN_THREADS, GDN_MAX_POINTS, … (field names, upper-cased)."""

    model_config = SettingsConfigDict(env_prefix="GDN_", extra="ignore")

    model_dir: Path = Field(DEFAULT_MODEL_DIR, description="Folder of the exported ONNX model.")
    threads: int = Field(1, ge=1, le=64, description="onnxruntime intra-op threads per worker.")
    providers: Annotated[Literal["cpu", "cuda"], BeforeValidator(_lower)] = Field(
        "cpu",
        description="onnxruntime execution providers of the model's sessions: cpu, or cuda "
        "(CUDAExecutionProvider, then the CPU for what CUDA cannot run; needs onnxruntime-gpu, "
        "the [gpu] extra, and a CUDA device: start-up fails, naming GDN_PROVIDERS, without "
        "them). GET /v1/model shows the providers each session runs on.",
    )
    denoiser_precision: Precision = Field(
        SERVICE_PRECISION,
        description="The generator graph's precision: fp32 (as exported), int8 (its "
        "dynamically quantized twin, denoiser.int8.onnx: 1.8× faster a call on a CPU, "
        "grasp success within 1 point; BENCHMARKS.md), or auto: int8 where the model folder "
        "holds it and the sessions run on the CPU, else fp32. GET /v1/model shows the one "
        "in use.",
    )
    min_points: int = Field(64, ge=16, description="Fewest points a request may send.")
    max_points: int = Field(200_000, ge=1024, description="Most points a request may send.")
    max_scene_points: int = Field(
        500_000,
        ge=1,
        description="Most scene points a request may send (scene_points, or depth.scene's "
        "valid pixels outside the mask).",
    )
    max_grasps: int = Field(1000, ge=1, description="Largest num_grasps a request may ask.")
    max_depth_pixels: int = Field(
        1920 * 1200,
        ge=1,
        description="Largest width × height of a request's depth image (and its mask); its "
        "valid pixels count as points (min_points to max_points).",
    )
    max_sample_rounds: int = Field(
        3,
        ge=1,
        le=10,
        description="Sampling rounds of a request with min_grasps (num_grasps each) at most.",
    )
    max_refine_steps: int = Field(
        5,
        ge=0,
        le=50,
        description="Largest refine_steps a request may ask (each step adds an evaluator call on "
        "13 × the ranked grasps); 0: refinement refused.",
    )
    max_body_bytes: int = Field(
        16 * 1024 * 1024,
        ge=1024,
        description="Larger bodies (and gRPC messages) get 413 (RESOURCE_EXHAUSTED). 16 MiB holds "
        "the largest depth image (1920 × 1200 float32 in base64: 12.3 MB) and max_points or "
        "max_scene_points in their base64 forms.",
    )
    body_timeout_s: float = Field(
        30.0,
        gt=0,
        le=600,
        description="Longest time a grasp request's body may take to arrive; slower ones get 408 "
        "(a slow uploader holds no slot, but a connection and its buffer).",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0,
        le=600,
        description="Longest time a request's headers may take to arrive (from their first byte, "
        "or from the connection for its first request); slower connections are closed.",
    )
    max_pending_bodies: int = Field(
        8,
        ge=1,
        description="Grasp request bodies received at once per worker (before admission); more "
        "get 503 + Retry-After at once, from their headers: bounds the memory of buffered "
        "bodies (max_pending_bodies × max_body_bytes).",
    )
    max_concurrency: int = Field(
        2,
        ge=1,
        description="Grasp requests computed at once per worker (REST and gRPC together, from "
        "their complete body to their response); more wait admission_wait_ms, then get 503 + "
        "Retry-After (RESOURCE_EXHAUSTED).",
    )
    request_timeout_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        description="Server-side deadline of a grasp request, from its admission (REST: the "
        "X-Request-Timeout header, gRPC: the call's deadline, when shorter). Checked between "
        "the stages and the denoising steps: past it the work stops, 504 (DEADLINE_EXCEEDED).",
    )
    max_request_cost: int = Field(
        3_000_000,
        ge=1,
        description="Largest cost of one grasp request: num_grasps × sampling rounds × "
        "(denoising steps (the sampler's + guidance's K) × (1 + guidance's M) + 7 × the "
        "evaluator's guidance steps) × (1 + refine_steps). The default request costs 4 600 "
        "on a model with an evaluator (3 900 without); a costlier one is a 422 naming the "
        "fields that make it.",
    )
    admission_wait_ms: int = Field(
        200,
        ge=0,
        le=60_000,
        description="How long a grasp request arriving at the limit waits for a slot before "
        "its 503 (0: shed at once). Bridges a worker that is full for a moment.",
    )
    retry_after_s: int = Field(1, ge=1, description="Retry-After of a 503 when saturated.")
    max_coordinate: float = Field(
        100.0,
        gt=0,
        description="Largest |x|, |y|, |z| of a point, |translation| of a camera_pose and |table "
        "height| (m). Beyond it lies a unit or sensor error (millimetres sent as metres, "
        "uninitialised memory), and float32 model inputs lose their precision or overflow.",
    )
    pose_tolerance: float = Field(
        1e-4, gt=0, description="Max |RᵀR − I| and |det R − 1| of a camera_pose."
    )
    api_keys: str = Field(
        "",
        description="Comma-separated API keys; when set, /v1/* needs `Authorization: Bearer "
        "<key>` (health and metrics stay open). Empty: no authentication.",
        repr=False,
    )
    warmup_runs: int = Field(
        1, ge=1, le=1000, description="Inferences run at start-up before /readyz says ready."
    )
    remove_outliers: bool = Field(
        False,
        description="Statistical outlier removal (k = 16, 2.5 σ) before downsampling, for noisy "
        "sensors. Off by default: training's clouds had none, and on clean views it deletes the "
        "sparse far ends of grazing surfaces (gdn_core.pointcloud).",
    )

    host: str = Field(
        "127.0.0.1",
        description="Interface the gRPC server binds (`gdn serve --host` sets it for REST and "
        "gRPC alike; 0.0.0.0 in a container).",
    )
    grpc_port: Annotated[int, BeforeValidator(_port_or_off)] = Field(
        50051,
        ge=0,
        le=65535,
        description="Port of API v1 over gRPC, served beside REST by each worker (SO_REUSEPORT); "
        "0 or off: no gRPC server. Messages over max_body_bytes are refused.",
    )

    def api_key_list(self) -> list[str]:
        return [k.strip() for k in self.api_keys.split(",") if k.strip()]


@lru_cache
def get_settings() -> ServiceSettings:
    return ServiceSettings()
