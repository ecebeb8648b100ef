"""The generator's precision (GDN_DENOISER_PRECISION): which graph each setting picks, that the
shipped int8 twin is its fp32 graph quantized (no stale twin), and that its noise predictions on a
real request's inputs stay near the fp32 graph's (the success figures: BENCHMARKS.md, "int8")."""

from __future__ import annotations

import shutil
import typing

import numpy as np
import pytest

from gdn_inference.model import GraspModel
from gdn_inference.runtime import (
    PRECISION_SETTING,
    PRECISIONS,
    generator_file,
    int8_file,
    onnx_session,
)
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import DEFAULT_MODEL_DIR, Precision, ServiceSettings


def test_each_precision_picks_its_graph(tmp_path):
    assert int8_file("denoiser.onnx") == "denoiser.int8.onnx"
    assert int8_file("decoder.onnx") == "decoder.int8.onnx"
    # no twin: auto is fp32, int8 is refused naming the setting and the command that writes it
    assert generator_file(tmp_path, "denoiser.onnx", "auto") == "denoiser.onnx"
    refusal = f"{PRECISION_SETTING}=int8: .* holds no denoiser.int8.onnx .*gdn quantize"
    with pytest.raises(FileNotFoundError, match=refusal):
        generator_file(tmp_path, "denoiser.onnx", "int8")
    (tmp_path / "denoiser.int8.onnx").touch()
    assert generator_file(tmp_path, "denoiser.onnx", "auto") == "denoiser.int8.onnx"
    assert generator_file(tmp_path, "denoiser.onnx", "int8") == "denoiser.int8.onnx"
    assert generator_file(tmp_path, "denoiser.onnx", "fp32") == "denoiser.onnx"
    # on CUDA auto keeps fp32 (no int8 Gemm there); int8 asked for is int8
    assert generator_file(tmp_path, "denoiser.onnx", "auto", "cuda") == "denoiser.onnx"
    assert generator_file(tmp_path, "denoiser.onnx", "int8", "cuda") == "denoiser.int8.onnx"
    with pytest.raises(ValueError, match="precision must be one of"):
        generator_file(tmp_path, "denoiser.onnx", "fp16")
    # the setting offers exactly these
    assert typing.get_args(typing.get_args(Precision)[0]) == PRECISIONS
    with pytest.raises(ValueError, match="denoiser_precision"):
        ServiceSettings(denoiser_precision="fp16")


def _feeds(pipeline: GraspPipeline) -> list[dict[str, np.ndarray]]:
    """The generator's feeds of one real request (the golden view, the service's sampler)."""
    with np.load(DEFAULT_MODEL_DIR.parents[1] / "tests" / "fixtures" / "golden_pipeline.npz") as z:
        points, pose = z["points_camera"], z["T_base_camera"]
    recorded = []
    session = pipeline.model.generator
    run = session.run

    def record(outputs, feeds):
        recorded.append({k: v.copy() for k, v in feeds.items()})
        return run(outputs, feeds)

    session.run = record
    try:
        pipeline.run(GraspRequest(points=points.tolist(), camera_pose=pose.tolist(), seed=4))
    finally:
        del session.run
    return recorded


@pytest.fixture(scope="module")
def fp32_pipeline() -> GraspPipeline:
    return GraspPipeline(ServiceSettings(denoiser_precision="fp32"))


def test_the_shipped_int8_twin_is_its_fp32_graph_quantized(tmp_path, fp32_pipeline):
    pytest.importorskip("onnx")
    from gdn_train.export import quantize_generator

    for name in ("encoder.onnx", "denoiser.onnx"):
        shutil.copy(DEFAULT_MODEL_DIR / name, tmp_path / name)
    assert quantize_generator(tmp_path) == tmp_path / "denoiser.int8.onnx"
    fresh = onnx_session(tmp_path / "denoiser.int8.onnx", 1)
    shipped = GraspModel(DEFAULT_MODEL_DIR, precision="int8")
    assert shipped.precision == "int8" and shipped.generator_file == "denoiser.int8.onnx"
    for feeds in _feeds(fp32_pipeline)[::4]:
        np.testing.assert_allclose(
            shipped.generator.run(None, feeds)[0], fresh.run(None, feeds)[0], rtol=1e-6, atol=1e-6
        )


def test_int8_noise_predictions_stay_near_the_fp32_graphs(fp32_pipeline):
    int8 = GraspModel(DEFAULT_MODEL_DIR, precision="int8").generator
    errors = []
    for feeds in _feeds(fp32_pipeline):
        exact = fp32_pipeline.model.generator.run(None, feeds)[0]
        approx = int8.run(None, feeds)[0]
        errors.append(np.linalg.norm(approx - exact) / np.linalg.norm(exact))
    # 13 calls at batch 100 (10 DDIM jumps, 3 extra at i = 1): the second on-policy round's
    # graphs measured 0.016 at the middle jumps to 0.20 at the last extra step (median 0.057;
    # the first round's 0.097 there): relative to ε, which is smallest at i = 1, where this
    # generator predicts it best. `gdn eval` and `gdn pick` measure the int8 path (MODEL.md).
    assert len(errors) == 13
    assert np.median(errors) < 0.08 and max(errors) < 0.25
    # and it is no copy of the fp32 graph: quantization moved every call's output
    assert min(errors) > 1e-4
