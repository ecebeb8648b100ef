"""The networks: PointNet++ encoder, GDN's FiLM residual denoiser, and the two baselines.

Paper (section "Architecture and Implementation Details"): the partial cloud (1024 points) →
PointNet++ → z_p ∈ R^256; the diffusion step i → sinusoidal z_i; context c = Linear([z_p, z_i]);
the grasp (flattened R ∈ R^9 + normalised translation) → Linear + Mish → z_G ∈ R^256; 4 residual
blocks z ← z + a(c) ⊙ Mish(Linear(z)) + b(c); Linear → ε ∈ R^6.

Baselines on the same encoder and blocks: GDN-Euclidean (6D rotation + translation in and ε ∈ R^9
out, Euclidean DDPM) and the CVAE (blocks 1–2 encode to a Gaussian latent of size 4, blocks 3–4
decode it to 6D rotation + translation).

Inputs are already normalised (`gdn_train.config.ModelConfig.translation_scale`): points and
translations in the model frame divided by the scale. The encoder's neighbourhood indices come
from `gdn_core.pointnet_groups` (NumPy, outside the graph); here they are only gathered.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import Tensor, nn

from gdn_train.config import ModelConfig


def _mlp(sizes: list[int]) -> nn.Sequential:
    """Linear + ReLU layers of the given widths (PointNet++'s shared MLPs)."""
    layers: list[nn.Module] = []
    for a, b in itertools.pairwise(sizes):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


def mish_exp_form(x: Tensor) -> Tensor:
    """Mish written as x · n / (n + 2) with n = eˣ (eˣ + 2): tanh(log(1 + eˣ)) = n / (n + 2).

    What the ONNX graphs hold: onnxruntime's Softplus kernel is scalar and took over half of the
    denoiser's CPU time, while Exp, Mul and Div are vectorised. eˣ is clamped at x = 20, past
    which n / (n + 2) is 1 in float32.
    """
    e = torch.exp(torch.clamp(x, max=20.0))
    n = e * (e + 2.0)
    return x * (n / (n + 2.0))


def mish(x: Tensor) -> Tensor:
    """Mish, x · tanh(softplus(x)), elementwise: torch's kernel, `mish_exp_form` in an export."""
    if torch.onnx.is_in_onnx_export():
        return mish_exp_form(x)
    return nn.functional.mish(x)


class Mish(nn.Module):
    """`mish` as a layer (no parameters: checkpoints are those of `nn.Mish`)."""

    def forward(self, x: Tensor) -> Tensor:
        return mish(x)


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """x (B, P, C) gathered at idx (B, *S) of int64 → (B, *S, C)."""
    B, _, C = x.shape
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, C))
    return out.reshape(*idx.shape, C)


class SetAbstraction(nn.Module):
    """One PointNet++ level: gather neighbourhoods, shared MLP on [Δxyz / r, features], max-pool."""

    def __init__(self, in_features: int, mlp: list[int], radius: float, scale: float):
        super().__init__()
        self.mlp = _mlp([3 + in_features, *mlp])
        # Offsets of a neighbourhood are divided by its radius (in normalised units) so every
        # level's MLP sees coordinates of order 1.
        self.inv_radius = scale / radius

    def forward(
        self, xyz: Tensor, features: Tensor | None, centroid_idx: Tensor, neighbour_idx: Tensor
    ) -> tuple[Tensor, Tensor]:
        """xyz (B, P, 3), features (B, P, C) or None, indices (B, S) and (B, S, K).

        Returns the centroids (B, S, 3) and their features (B, S, mlp[-1]).
        """
        centroids = gather_points(xyz, centroid_idx)
        offsets = (gather_points(xyz, neighbour_idx) - centroids.unsqueeze(2)) * self.inv_radius
        if features is not None:
            offsets = torch.cat([offsets, gather_points(features, neighbour_idx)], dim=-1)
        return centroids, self.mlp(offsets).amax(dim=2)


class PointNetEncoder(nn.Module):
    """PointNet++ (single-scale grouping): two set abstractions, a global one, → z_p."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        levels = cfg.grouping_levels()
        self.sa1 = SetAbstraction(0, list(cfg.sa1_mlp), levels[0].radius, cfg.translation_scale)
        self.sa2 = SetAbstraction(
            cfg.sa1_mlp[-1], list(cfg.sa2_mlp), levels[1].radius, cfg.translation_scale
        )
        self.global_mlp = _mlp([3 + cfg.sa2_mlp[-1], *cfg.global_mlp])
        self.head = nn.Sequential(nn.Linear(cfg.global_mlp[-1], cfg.point_dim), Mish())

    def forward(
        self,
        points: Tensor,
        centroids1: Tensor,
        neighbours1: Tensor,
        centroids2: Tensor,
        neighbours2: Tensor,
    ) -> Tensor:
        """points (B, P, 3) normalised; indices from `pointnet_groups` → z_p (B, point_dim)."""
        xyz1, f1 = self.sa1(points, None, centroids1, neighbours1)
        xyz2, f2 = self.sa2(xyz1, f1, centroids2, neighbours2)
        pooled = self.global_mlp(torch.cat([xyz2, f2], dim=-1)).amax(dim=1)
        return self.head(pooled)


def sinusoidal_embedding(i: Tensor, dim: int) -> Tensor:
    """Transformer positional embedding of integer steps i (N,) → (N, dim)."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=i.device) / half
    )
    angles = i.to(torch.float32).unsqueeze(-1) * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class FiLMResidualBlock(nn.Module):
    """z ← z + a(c) ⊙ Mish(Linear(z)) + b(c)."""

    def __init__(self, hidden: int, context: int):
        super().__init__()
        self.linear = nn.Linear(hidden, hidden)
        self.film = nn.Linear(context, 2 * hidden)

    def forward(self, z: Tensor, c: Tensor) -> Tensor:
        a, b = self.film(c).chunk(2, dim=-1)
        return z + a * mish(self.linear(z)) + b


class Denoiser(nn.Module):
    """ε_θ(G_i, i, z_p): GDN's (grasp_dim 12 → 6) or GDN-Euclidean's (9 → 9)."""

    def __init__(self, cfg: ModelConfig, grasp_dim: int, out_dim: int):
        super().__init__()
        self.step_dim = cfg.step_dim
        self.context = nn.Linear(cfg.point_dim + cfg.step_dim, cfg.point_dim)
        self.embed = nn.Sequential(nn.Linear(grasp_dim, cfg.hidden), Mish())
        self.blocks = nn.ModuleList(
            FiLMResidualBlock(cfg.hidden, cfg.point_dim) for _ in range(cfg.num_blocks)
        )
        self.out = nn.Linear(cfg.hidden, out_dim)

    def forward(self, grasp: Tensor, i: Tensor, z_p: Tensor) -> Tensor:
        """grasp (N, grasp_dim), i (N,) int64 steps, z_p (N, point_dim) → ε (N, out_dim)."""
        c = self.context(torch.cat([z_p, sinusoidal_embedding(i, self.step_dim)], dim=-1))
        z = self.embed(grasp)
        for block in self.blocks:
            z = block(z, c)
        return self.out(z)


class CVAE(nn.Module):
    """The CVAE baseline: blocks 1–2 encode (R flat, t) to N(μ, σ²) in R^latent, 3–4 decode.

    The decoder outputs [t (3), 6D rotation (6)]; its context is Linear(z_p) (no step).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.num_blocks < 2 or cfg.num_blocks % 2:
            raise ValueError(f"the CVAE splits its blocks in two; got {cfg.num_blocks}")
        half = cfg.num_blocks // 2
        self.latent_dim = cfg.latent_dim
        self.context = nn.Linear(cfg.point_dim, cfg.point_dim)
        self.embed = nn.Sequential(nn.Linear(12, cfg.hidden), Mish())
        self.enc_blocks = nn.ModuleList(
            FiLMResidualBlock(cfg.hidden, cfg.point_dim) for _ in range(half)
        )
        self.to_latent = nn.Linear(cfg.hidden, 2 * cfg.latent_dim)
        self.from_latent = nn.Sequential(nn.Linear(cfg.latent_dim, cfg.hidden), Mish())
        self.dec_blocks = nn.ModuleList(
            FiLMResidualBlock(cfg.hidden, cfg.point_dim) for _ in range(half)
        )
        self.out = nn.Linear(cfg.hidden, 9)

    def encode(self, grasp: Tensor, z_p: Tensor) -> tuple[Tensor, Tensor]:
        """grasp (N, 12) = [R flat, t], z_p (N, point_dim) → μ, log σ² (N, latent)."""
        c = self.context(z_p)
        z = self.embed(grasp)
        for block in self.enc_blocks:
            z = block(z, c)
        mu, logvar = self.to_latent(z).chunk(2, dim=-1)
        return mu, logvar

    def decode(self, latent: Tensor, z_p: Tensor) -> Tensor:
        """latent (N, latent), z_p (N, point_dim) → [t (3), 6D rotation (6)] (N, 9)."""
        c = self.context(z_p)
        z = self.from_latent(latent)
        for block in self.dec_blocks:
            z = block(z, c)
        return self.out(z)


class CVAEDecoder(nn.Module):
    """The CVAE's sampling half as its own module, for export: (latent, z_p) → (N, 9)."""

    def __init__(self, cvae: CVAE):
        super().__init__()
        self.cvae = cvae

    def forward(self, latent: Tensor, z_p: Tensor) -> Tensor:
        return self.cvae.decode(latent, z_p)


def build_generator(cfg: ModelConfig) -> nn.Module:
    """The grasp network of cfg.kind: Denoiser (gdn, euclidean) or CVAE."""
    if cfg.kind == "gdn":
        return Denoiser(cfg, grasp_dim=12, out_dim=6)
    if cfg.kind == "euclidean":
        return Denoiser(cfg, grasp_dim=9, out_dim=9)
    if cfg.kind == "cvae":
        return CVAE(cfg)
    raise ValueError(f"unknown model kind {cfg.kind!r}")
