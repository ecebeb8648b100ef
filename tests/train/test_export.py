"""ONNX export: onnxruntime (through the service's GraspModel) against torch on random and on
real inputs, dynamic batch sizes, and the metadata contract between training and the service."""

import json
import re
import shutil

import numpy as np
import pytest
import torch

from gdn_core import diffusion
from gdn_core.grasp_codec import pose_to_rotmat_input, pose_to_sixd_vector
from gdn_core.model_metadata import METADATA_KEY, REQUIRED_FIELDS, validate_metadata
from gdn_core.pointnet_groups import batch_pointnet_groups
from gdn_core.schedule import DiffusionSchedule, cosine_schedule
from gdn_data.generate import dataset_hash
from gdn_data.loader import load_records, view_in_model_frame
from gdn_inference.model import GraspModel
from gdn_train.config import MODEL_KINDS
from gdn_train.export import load_trained

pytestmark = pytest.mark.slow  # the session's tiny training runs and their exports

ATOL = 1e-4  # float32 graphs: measured max |ONNX − torch| is ~1e-6 on these models


@pytest.fixture(scope="module")
def pairs(exported_models, tiny_runs):
    """kind → (GraspModel, torch EMA model, config)."""
    out = {}
    for kind in MODEL_KINDS:
        cfg, model, _ = load_trained(tiny_runs[kind])
        out[kind] = (GraspModel(exported_models[kind]), model, cfg)
    return out


@pytest.fixture(scope="module")
def records(small_dataset):
    return load_records(small_dataset)


def _torch_encode(model, cfg, points_model: np.ndarray) -> np.ndarray:
    groups = batch_pointnet_groups(points_model, cfg.model.grouping_levels())
    inputs = [torch.as_tensor(points_model / cfg.model.translation_scale, dtype=torch.float32)]
    inputs += [torch.as_tensor(a) for pair in groups for a in pair]
    with torch.no_grad():
        return model.encoder(*inputs).numpy()


def _torch_generator(model, kind: str, x: np.ndarray, step: int, z_p: np.ndarray) -> np.ndarray:
    x, z = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(z_p)
    with torch.no_grad():
        if kind == "cvae":
            return model.generator.decode(x, z).numpy()
        return model.generator(x, torch.tensor([step]), z).numpy()


def _onnx_generator(onnx_model: GraspModel, x: np.ndarray, step: int, z_p: np.ndarray):
    if onnx_model.kind == "cvae":
        return onnx_model.decode(x, z_p)
    return onnx_model.predict_noise(x, step, z_p)


def _assert_close(a: np.ndarray, b: np.ndarray, what: str) -> float:
    diff = float(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)).max())
    assert diff <= ATOL, f"{what}: max |ONNX − torch| = {diff:.2e}"
    return diff


# ---------------------------------------------------------------- parity


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_onnx_matches_torch_on_random_inputs_at_any_batch_size(pairs, kind):
    onnx_model, model, cfg = pairs[kind]
    rng = np.random.default_rng(0)
    diffs = []
    for batch in (1, 7):
        # model-frame clouds of 5–15 cm objects, centred like the model frame makes them
        clouds = rng.standard_normal((batch, cfg.model.num_points, 3)) * rng.uniform(
            0.02, 0.08, (batch, 1, 3)
        )
        clouds -= clouds.mean(axis=1, keepdims=True)
        z_onnx = onnx_model.encode(clouds)
        assert z_onnx.shape == (batch, cfg.model.point_dim) and z_onnx.dtype == np.float32
        diffs.append(_assert_close(z_onnx, _torch_encode(model, cfg, clouds), f"z_p B={batch}"))
    width = {"gdn": 12, "euclidean": 9, "cvae": cfg.model.latent_dim}[kind]
    out_width = {"gdn": 6, "euclidean": 9, "cvae": 9}[kind]
    z_p = z_onnx[3:4]
    for n in (1, 7, 64):
        x = rng.standard_normal((n, width))
        for step in (1, 37, cfg.model.num_diffusion_steps):
            got = _onnx_generator(onnx_model, x, step, z_p)
            assert got.shape == (n, out_width)
            want = _torch_generator(model, kind, x, step, z_p)
            diffs.append(_assert_close(got, want, f"generator N={n} i={step}"))
    print(f"{kind}: max |ONNX − torch| {max(diffs):.1e}")


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_onnx_matches_torch_on_real_views_and_grasps(pairs, records, kind):
    """Stored views of the --small dataset in their model frame, with their successful grasps
    noised to the steps the sampler visits."""
    onnx_model, model, cfg = pairs[kind]
    scale = cfg.model.translation_scale
    schedule = cosine_schedule(cfg.model.num_diffusion_steps)
    rng = np.random.default_rng(1)
    views = [(rec, v) for rec in records[::4] for v in range(len(rec.view_points))]
    points = np.stack([view_in_model_frame(rec, v)[0] for rec, v in views])
    z_onnx = onnx_model.encode(points)
    diffs = [_assert_close(z_onnx, _torch_encode(model, cfg, points), f"z_p of {len(views)} views")]
    assert np.abs(z_onnx[0] - z_onnx[2]).max() > 1e-4  # different objects, different codes
    for b, (rec, v) in enumerate(views[:4]):
        _, T_model_obj, _ = view_in_model_frame(rec, v)
        T = T_model_obj @ rec.successes[:32]
        t0, R0 = T[:, :3, 3] / scale, T[:, :3, :3]
        assert np.abs(t0).max() < 1.0  # the translations fit the normalised box
        z_p = z_onnx[b : b + 1]
        if kind == "cvae":
            with torch.no_grad():
                grasp = torch.as_tensor(pose_to_rotmat_input(t0, R0), dtype=torch.float32)
                mu, _ = model.generator.encode(grasp, torch.as_tensor(z_p).expand(len(t0), -1))
            latent = mu.numpy()
            want = _torch_generator(model, kind, latent, 0, z_p)
            diffs.append(_assert_close(onnx_model.decode(latent, z_p), want, "cvae decode"))
            continue
        for i in (1, 30, 81, 100):
            if kind == "gdn":
                t_i, R_i, _ = diffusion.forward_noise(t0, R0, i, rng, schedule)
                x = pose_to_rotmat_input(t_i, R_i)
            else:
                ab = schedule.alpha_bars[i]
                x0 = pose_to_sixd_vector(t0, R0)
                x = np.sqrt(ab) * x0 + np.sqrt(1 - ab) * rng.standard_normal(x0.shape)
            want = _torch_generator(model, kind, x, i, z_p)
            diffs.append(_assert_close(onnx_model.predict_noise(x, i, z_p), want, f"i={i}"))
    print(f"{kind}: max |ONNX − torch| on real inputs {max(diffs):.1e}")


def test_the_service_checks_its_generator_calls(pairs):
    gdn, _, _ = pairs["gdn"]
    z_p = gdn.encode(np.zeros((2, gdn.num_points, 3)) + np.arange(gdn.num_points)[None, :, None])
    # a float64 code (e.g. one computed by hand) is cast like the grasps are
    x = np.random.default_rng(2).standard_normal((3, 12))
    np.testing.assert_array_equal(
        gdn.predict_noise(x, 5, z_p[:1].astype(np.float64)), gdn.predict_noise(x, 5, z_p[:1])
    )
    with pytest.raises(ValueError, match="one cloud"):
        gdn.predict_noise(np.zeros((3, 12)), 5, z_p)  # two clouds' codes
    with pytest.raises(ValueError, match="no decoder"):
        gdn.decode(np.zeros((3, 4)), z_p[:1])
    with pytest.raises(ValueError, match="no denoiser"):
        pairs["cvae"][0].predict_noise(np.zeros((3, 12)), 5, z_p[:1])
    with pytest.raises(ValueError, match="points_model"):
        gdn.encode(np.zeros((gdn.num_points, 3)))


# ---------------------------------------------------------------- metadata


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_metadata_is_complete_and_says_what_the_model_was_trained_with(
    pairs, exported_models, tiny_runs, small_dataset, kind
):
    onnx_model, _, cfg = pairs[kind]
    meta = onnx_model.metadata
    validate_metadata(meta)
    assert json.loads((exported_models[kind] / "metadata.json").read_text()) == meta
    m = cfg.model
    assert meta["model_kind"] == kind
    assert meta["rotation"] == ("rotmat" if kind == "gdn" else "sixd")
    assert meta["num_points"] == meta["preprocess"]["num_points"] == m.num_points
    assert meta["translation_scale"] == m.translation_scale
    assert meta["grouping"] == [g.to_metadata() for g in m.grouping_levels()]
    assert [g.to_metadata() for g in onnx_model.levels] == meta["grouping"]
    if kind == "cvae":
        assert meta["diffusion"] is None and meta["latent_dim"] == m.latent_dim
        assert onnx_model.schedule is None
    else:
        assert meta["latent_dim"] is None
        schedule = DiffusionSchedule.from_metadata(meta["diffusion"])
        np.testing.assert_array_equal(
            schedule.alpha_bars, cosine_schedule(m.num_diffusion_steps).alpha_bars
        )
    assert meta["dataset"]["hash"] == dataset_hash(small_dataset)
    assert meta["dataset"]["num_train_objects"] == meta["dataset"]["num_test_objects"] == 11
    ckpt = torch.load(tiny_runs[kind] / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert meta["training"]["steps"] == ckpt["step"]
    assert meta["training"]["config"] == json.loads(json.dumps(cfg.to_dict()))
    assert meta["training"]["final_loss"] == ckpt["history"][-1][1]
    for graph in ("encoder", "generator"):
        assert (exported_models[kind] / meta["graphs"][graph]["file"]).is_file()
    assert not list(exported_models[kind].glob("*.data"))  # self-contained graphs


@pytest.mark.parametrize("field", sorted(REQUIRED_FIELDS))
def test_deleting_a_required_field_fails_validation_naming_it(pairs, field):
    meta = json.loads(json.dumps(pairs["gdn"][0].metadata))
    del meta[field]
    with pytest.raises(ValueError, match=re.escape(repr(field))):
        validate_metadata(meta)


def _rewrite_metadata(path, change) -> None:
    """Apply change(dict) → dict | None to an ONNX graph's embedded metadata (None removes it)."""
    import onnx

    proto = onnx.load(str(path))
    entries = [e for e in proto.metadata_props if e.key == METADATA_KEY]
    assert len(entries) == 1
    new = change(json.loads(entries[0].value))
    del proto.metadata_props[:]
    if new is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = METADATA_KEY, json.dumps(new)
    onnx.save_model(proto, str(path))


def test_grasp_model_refuses_mismatched_or_missing_metadata(exported_models, tmp_path):
    source = exported_models["gdn"]
    GraspModel(source)  # the export itself loads

    def copy(name: str):
        folder = tmp_path / name
        shutil.copytree(source, folder)
        return folder

    folder = copy("other_scale")
    _rewrite_metadata(folder / "denoiser.onnx", lambda m: m | {"translation_scale": 0.31})
    with pytest.raises(ValueError, match=r"generator's metadata \(denoiser.onnx\) differs"):
        GraspModel(folder)
    # the int8 twin is held to the same metadata
    folder = copy("other_scale_int8")
    _rewrite_metadata(folder / "denoiser.int8.onnx", lambda m: m | {"translation_scale": 0.31})
    GraspModel(folder, precision="fp32")
    with pytest.raises(ValueError, match=r"metadata \(denoiser.int8.onnx\) differs"):
        GraspModel(folder, precision="int8")
    folder = copy("no_generator_metadata")
    _rewrite_metadata(folder / "denoiser.onnx", lambda m: None)
    with pytest.raises(ValueError, match=r"generator's metadata .*differs"):
        GraspModel(folder)
    folder = copy("other_frame")
    for graph in ("encoder.onnx", "denoiser.onnx"):
        _rewrite_metadata(folder / graph, lambda m: m | {"model_frame": "camera axes"})
    with pytest.raises(ValueError, match="trained in the model frame 'camera axes'"):
        GraspModel(folder)
    folder = copy("no_encoder_metadata")
    _rewrite_metadata(folder / "encoder.onnx", lambda m: None)
    with pytest.raises(ValueError, match="carries no"):
        GraspModel(folder)
    folder = copy("incomplete")
    _rewrite_metadata(
        folder / "encoder.onnx", lambda m: {k: v for k, v in m.items() if k != "grouping"}
    )
    with pytest.raises(ValueError, match="'grouping'"):
        GraspModel(folder)
    (folder / "encoder.onnx").unlink()
    with pytest.raises(FileNotFoundError, match=r"encoder\.onnx"):
        GraspModel(folder)


def test_gdn_export_command(tiny_runs, tmp_path):
    from typer.testing import CliRunner

    from gdn_cli.main import app

    out = tmp_path / "cvae"
    result = CliRunner().invoke(app, ["export", str(tiny_runs["cvae"]), "--out", str(out)])
    assert result.exit_code == 0, result.output
    model = GraspModel(out)
    assert model.kind == "cvae" and model.metadata["training"]["steps"] == 12
