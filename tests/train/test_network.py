"""The networks and the config: shapes, what the encoder is invariant to and what the denoiser
depends on, the CVAE's two halves, and the TOML loader's checks."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from gdn_core.pointcloud import preprocess_points
from gdn_core.pointnet_groups import batch_pointnet_groups
from gdn_train.config import Config, ModelConfig, TrainConfig, config_from_dict, load_config
from gdn_train.network import (
    CVAE,
    CVAEDecoder,
    Denoiser,
    FiLMResidualBlock,
    PointNetEncoder,
    build_generator,
    gather_points,
    mish_exp_form,
    sinusoidal_embedding,
)

CI_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ci.toml"
CFG = load_config(CI_CONFIG).model


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # tiny networks: a second thread only adds contention on a shared 2-core machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _clouds(batch: int, seed: int = 0) -> np.ndarray:
    """(batch, 1024, 3) preprocessed model-frame clouds of noisy boxes, in metres."""
    rng = np.random.default_rng(seed)
    clouds = []
    for _ in range(batch):
        size = rng.uniform(0.03, 0.12, 3)
        raw = rng.uniform(-0.5, 0.5, (4000, 3)) * size
        raw[np.arange(4000), rng.integers(0, 3, 4000)] = 0.5 * size[rng.integers(0, 3)]
        cloud = preprocess_points(raw + 0.001 * rng.standard_normal(raw.shape), 1024)
        clouds.append(cloud - cloud.mean(axis=0))
    return np.stack(clouds)


def _encoder_inputs(clouds: np.ndarray, cfg: ModelConfig = CFG) -> list[torch.Tensor]:
    groups = batch_pointnet_groups(clouds, cfg.grouping_levels())
    return [torch.as_tensor(clouds / cfg.translation_scale, dtype=torch.float32)] + [
        torch.as_tensor(a) for pair in groups for a in pair
    ]


@pytest.fixture(scope="module")
def encoder() -> PointNetEncoder:
    torch.manual_seed(0)
    return PointNetEncoder(CFG).eval()


# ---------------------------------------------------------------- building blocks


def test_gather_points_matches_indexing():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 50, 4, generator=gen)
    idx = torch.randint(0, 50, (3, 7, 5), generator=gen)
    want = torch.stack([x[b][idx[b]] for b in range(3)])
    assert torch.equal(gather_points(x, idx), want)


def test_sinusoidal_embedding_is_the_transformer_formula():
    i = torch.tensor([0, 1, 17, 100])
    emb = sinusoidal_embedding(i, 32)
    assert emb.shape == (4, 32)
    k = np.arange(16)
    freqs = np.exp(-math.log(10000.0) * k / 16)
    for row, step in zip(emb.numpy(), (0, 1, 17, 100), strict=True):
        np.testing.assert_allclose(row[:16], np.sin(step * freqs), atol=1e-5)
        np.testing.assert_allclose(row[16:], np.cos(step * freqs), atol=1e-5)


def test_film_block_is_z_plus_a_mish_linear_plus_b():
    torch.manual_seed(1)
    block = FiLMResidualBlock(8, 5)
    z, c = torch.randn(6, 8), torch.randn(6, 5)
    a, b = block.film(c).chunk(2, dim=-1)
    want = z + a * torch.nn.functional.mish(block.linear(z)) + b
    torch.testing.assert_close(block(z, c), want)


# ---------------------------------------------------------------- encoder


@torch.no_grad()
def test_encoder_shape_and_dependence_on_the_points(encoder):
    clouds = _clouds(3)
    z = encoder(*_encoder_inputs(clouds))
    assert z.shape == (3, CFG.point_dim) and torch.isfinite(z).all()
    # each cloud its own code, computed per cloud: batching does not mix clouds
    assert (z[0] - z[1]).abs().max() > 1e-3
    torch.testing.assert_close(encoder(*_encoder_inputs(clouds[1:2])), z[1:2])
    # moving the points (same indices) changes the code
    inputs = _encoder_inputs(clouds[:1])
    moved = [inputs[0] * 1.2, *inputs[1:]]
    assert (encoder(*moved) - z[:1]).abs().max() > 1e-3


@torch.no_grad()
def test_encoder_is_invariant_to_the_order_within_balls_and_of_centroids(encoder):
    clouds = _clouds(2, seed=1)
    points, c1, n1, c2, n2 = _encoder_inputs(clouds)
    z = encoder(points, c1, n1, c2, n2)
    gen = torch.Generator().manual_seed(2)
    # 1. neighbours reordered within each ball, at both levels (max-pool)
    perm1 = torch.argsort(torch.rand(n1.shape, generator=gen), dim=-1)
    perm2 = torch.argsort(torch.rand(n2.shape, generator=gen), dim=-1)
    shuffled = encoder(points, c1, n1.gather(-1, perm1), c2, n2.gather(-1, perm2))
    torch.testing.assert_close(shuffled, z, atol=1e-6, rtol=0)
    # 2. level-1 centroids reordered, level 2's indices into them remapped (the global max-pool
    # and the gathers make the order irrelevant; a wrong index space would not be)
    order = torch.randperm(c1.shape[1], generator=gen)
    new_position = torch.argsort(order)
    reordered = encoder(points, c1[:, order], n1[:, order], new_position[c2], new_position[n2])
    torch.testing.assert_close(reordered, z, atol=1e-6, rtol=0)
    # 3. the cloud's points reordered, every index remapped
    order = torch.randperm(points.shape[1], generator=gen)
    new_position = torch.argsort(order)
    permuted = encoder(points[:, order], new_position[c1], new_position[n1], c2, n2)
    torch.testing.assert_close(permuted, z, atol=1e-6, rtol=0)
    # ... whereas other neighbourhoods (indices of other points) change it
    other = encoder(points, c1, torch.roll(n1, 1, dims=1), c2, n2)
    assert (other - z).abs().max() > 1e-4  # 100× the tolerance above


# ---------------------------------------------------------------- generators


@pytest.mark.parametrize("kind,width,out", [("gdn", 12, 6), ("euclidean", 9, 9)])
@torch.no_grad()
def test_denoiser_shapes_and_dependence_on_step_and_z_p(kind, width, out):
    torch.manual_seed(3)
    cfg = dataclasses.replace(CFG, kind=kind)
    net = build_generator(cfg).eval()
    assert isinstance(net, Denoiser)
    n = 10
    gen = torch.Generator().manual_seed(4)
    grasp, z_p = torch.randn(n, width, generator=gen), torch.randn(n, cfg.point_dim, generator=gen)
    i = torch.randint(1, cfg.num_diffusion_steps + 1, (n,), generator=gen)
    eps = net(grasp, i, z_p)
    assert eps.shape == (n, out) and torch.isfinite(eps).all()
    # row by row: no interaction between the grasps of a batch
    torch.testing.assert_close(net(grasp[3:4], i[3:4], z_p[3:4]), eps[3:4])

    def change(a: torch.Tensor, b: torch.Tensor) -> float:
        return float((a - b).abs().max(dim=-1).values.min())  # the least-changed row

    assert change(net(grasp, i % cfg.num_diffusion_steps + 1, z_p), eps) > 1e-4
    assert (
        change(net(grasp, torch.full_like(i, 50), z_p), net(grasp, torch.full_like(i, 51), z_p))
        > 1e-5
    )
    assert change(net(grasp, i, z_p + 0.5 * torch.randn(z_p.shape, generator=gen)), eps) > 1e-4
    assert change(net(grasp + 0.1, i, z_p), eps) > 1e-4


@pytest.mark.parametrize("kind", ["gdn", "euclidean", "cvae"])
@torch.no_grad()
def test_one_shared_context_broadcasts_like_a_repeated_one(kind):
    """The exported generators take one cloud's (1, D) code and (1,) step for N grasps; that
    must equal the training-time call with the context repeated per grasp."""
    torch.manual_seed(7)
    cfg = dataclasses.replace(CFG, kind=kind)
    net = build_generator(cfg).eval()
    gen = torch.Generator().manual_seed(8)
    n = 7
    z_p = torch.randn(1, cfg.point_dim, generator=gen)
    if kind == "cvae":
        latent = torch.randn(n, cfg.latent_dim, generator=gen)
        shared, repeated = net.decode(latent, z_p), net.decode(latent, z_p.expand(n, -1))
    else:
        grasp = torch.randn(n, 12 if kind == "gdn" else 9, generator=gen)
        step = torch.tensor([37])
        shared = net(grasp, step, z_p)
        repeated = net(grasp, step.expand(n), z_p.expand(n, -1))
    assert shared.shape == repeated.shape == (n, 9 if kind != "gdn" else 6)
    torch.testing.assert_close(shared, repeated, atol=1e-6, rtol=0)


@torch.no_grad()
def test_cvae_encode_decode_shapes_and_inputs():
    torch.manual_seed(5)
    cfg = dataclasses.replace(CFG, kind="cvae", latent_dim=4)
    cvae = build_generator(cfg).eval()
    assert isinstance(cvae, CVAE)
    n = 9
    gen = torch.Generator().manual_seed(6)
    grasp, z_p = torch.randn(n, 12, generator=gen), torch.randn(n, cfg.point_dim, generator=gen)
    mu, logvar = cvae.encode(grasp, z_p)
    assert mu.shape == logvar.shape == (n, 4)
    assert (mu[0] - mu[1]).abs().max() > 1e-4  # the grasp enters the posterior
    latent = torch.randn(n, 4, generator=gen)
    out = cvae.decode(latent, z_p)
    assert out.shape == (n, 9) and torch.isfinite(out).all()
    torch.testing.assert_close(CVAEDecoder(cvae)(latent, z_p), out)
    # the decoder sees the latent and the cloud's code, nothing else
    assert (cvae.decode(latent + 1.0, z_p) - out).abs().max() > 1e-4
    assert (cvae.decode(latent, z_p + 1.0) - out).abs().max() > 1e-4
    with pytest.raises(ValueError, match="splits its blocks"):
        CVAE(dataclasses.replace(cfg, num_blocks=3))


# ---------------------------------------------------------------- config


def test_ci_config_loads():
    cfg = load_config(CI_CONFIG)
    assert cfg.model.kind == "gdn"
    assert cfg.model.sa1 == (128, 0.03, 16) and cfg.model.sa2 == (32, 0.06, 16)
    assert cfg.model.sa1_mlp == (16, 16, 32) and cfg.model.global_mlp == (64, 64)
    assert [(g.num_centroids, g.radius, g.num_neighbours) for g in cfg.model.grouping_levels()] == [
        (128, 0.03, 16),
        (32, 0.06, 16),
    ]
    assert cfg.train.data == "artifacts/data/small" and cfg.train.steps == 30
    # keys left out take the defaults
    assert cfg.model.num_points == ModelConfig().num_points
    assert cfg.train.learning_rate == TrainConfig().learning_rate
    # the dict a checkpoint stores reads back to the same config
    assert config_from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "text,where,key",
    [
        ("[model]\nkind = 'gdn'\nhiden = 64\n", "model", "hiden"),
        ("[train]\nsteps = 5\nlearning_rte = 1e-3\n", "train", "learning_rte"),
    ],
)
def test_config_rejects_unknown_keys(tmp_path, text, where, key):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=rf"\[{where}\].*{key}"):
        load_config(path)


def test_config_rejects_unknown_tables_and_bad_values(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[model]\nkind = 'gdn'\n[optim]\nlr = 1.0\n")
    with pytest.raises(ValueError, match="optim"):
        load_config(path)
    with pytest.raises(ValueError, match=r"model\.kind"):
        ModelConfig(kind="diffusion")
    with pytest.raises(ValueError, match=r"model\.kind"):
        config_from_dict({"model": {"kind": "vae"}})
    with pytest.raises(ValueError, match="radius"):
        ModelConfig(sa1=(128, 0.0, 16))
    with pytest.raises(ValueError, match="num_centroids"):
        ModelConfig(sa2=(0, 0.05, 16))
    assert Config() == config_from_dict({})


def test_mish_exp_form_is_torch_mish_over_the_whole_float32_range():
    # the form the ONNX graphs hold: no overflow at large x, no cancellation at negative x
    x = torch.cat(
        [torch.linspace(-100, 100, 20001), torch.tensor([-1e30, -88.0, 0.0, 19.99, 20.01, 1e30])]
    )
    ref = torch.nn.functional.mish(x.double())
    got = mish_exp_form(x).double()
    assert torch.isfinite(got).all()
    assert torch.allclose(got, ref, rtol=1e-6, atol=1e-37)  # below: float32 denormals
