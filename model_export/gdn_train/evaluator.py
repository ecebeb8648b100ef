"""The learned grasp evaluator: P(success) of a grasp for one observed cloud, in PyTorch.

Trained on the generator's own samples labelled by physics (`gdn_data.evaluator_data`), exported
to ONNX beside the generator (`evaluator.onnx`), run by the service (`gdn_inference.evaluator`).
Three designs share one network; each adds its terms into one hidden vector:
- every design embeds the grasp (`gdn_core.hand_crop.grasp_features`: the generator's own input
  layout [R flat, t / scale], and the table plane seen from the hand: its normal in the hand
  frame and the grasp centre's height above it);
- "latent" (a): + the generator's object latent z_p (the frozen encoder's output for the cloud
  the generator saw, table points included) → MLP. The cloud costs nothing more: z_p is already
  computed;
- "crop" (b): + a small PointNet over `gdn_core.hand_crop` (the K observed
  points in and around the closing region, in the hand frame): what the fingers will meet.
- "both": the sum of the two.
Loss: binary cross-entropy with the positives weighted by negatives / positives (class-balanced).
Calibration: Platt scaling P = σ(a · logit + b) fitted on validation objects the network never
trained on (temperature 1 / a plus a bias: the class balancing shifts the logits).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from gdn_core import hand_crop
from gdn_core.logistic import sigmoid
from gdn_core.model_metadata import EVALUATOR_KEY
from gdn_core.table import TablePlane, cloud_with_table

DESIGNS = ("latent", "crop", "both")


@dataclass(frozen=True)
class EvaluatorConfig:
    design: str = "both"
    hidden: int = 128
    epochs: int = 12
    batch_size: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.15  # of the training objects: calibration and early checks
    seed: int = 0
    crop_points: int = hand_crop.CROP_POINTS

    def __post_init__(self) -> None:
        if self.design not in DESIGNS:
            raise ValueError(f"design must be one of {DESIGNS}, got {self.design!r}")


@dataclass
class Examples:
    """Every labelled grasp of a set of evaluator shards, ready for the network.

    grasp (N, 16) float32 (`gdn_core.hand_crop.grasp_features`: the pose and the table seen
    from the hand) in the model frame; view (N,) index into z_p
    (V, D) float32; crop (N, K, 3) float32 and mask (N, K); success, kept (N,) bool; source (N,)
    int8 (`gdn_data.evaluator_data.SOURCES`); obj (N,) index into object_ids;
    T_model_hand (N, 4, 4) float32 the grasps; points (V, P, 3) float32 each view's cloud;
    planes (V, 4) each view's table plane (n, offset) in the model frame, zeros when floating.
    """

    grasp: np.ndarray
    view: np.ndarray
    z_p: np.ndarray
    crop: np.ndarray
    mask: np.ndarray
    success: np.ndarray
    kept: np.ndarray
    source: np.ndarray
    obj: np.ndarray
    T_model_hand: np.ndarray
    points: np.ndarray
    planes: np.ndarray
    object_ids: list[str] = field(default_factory=list)

    def subset_objects(self, objects: np.ndarray) -> np.ndarray:
        """Indices of the grasps of the given object indices."""
        return np.flatnonzero(np.isin(self.obj, objects))


def view_latent(model: Any, points_model: np.ndarray, table: np.ndarray) -> np.ndarray:
    """z_p (D,) of a stored view as the generator saw it (table (4,): n, offset; zeros: none)."""
    plane = TablePlane(table[:3], float(table[3])) if np.any(table[:3]) else None
    return model.encode(
        cloud_with_table(points_model.astype(float), plane, model.table_points)[None]
    )[0]


def build_examples(shards: list[dict[str, Any]], model: Any, crop_points: int) -> Examples:
    """The network's inputs for every grasp of the shards (`load_evaluator_data`), with the
    latents of `model` (a `gdn_inference.model.GraspModel`: the generator that sampled them)."""
    parts: dict[str, list] = {k: [] for k in Examples.__dataclass_fields__ if k != "object_ids"}
    views = 0
    for o, s in enumerate(tqdm(shards, desc="evaluator examples", unit="obj")):
        for v, (points, table) in enumerate(zip(s["points"], s["table"], strict=True)):
            rows = np.flatnonzero(s["view"] == v)
            T = s["T_model_hand"][rows].astype(np.float64)
            crop, mask = hand_crop.hand_crop(points, T, crop_points)
            normal = table[:3] if np.any(table[:3]) else None
            parts["grasp"].append(
                hand_crop.grasp_features(T, model.translation_scale, normal, float(table[3]))
            )
            parts["view"].append(np.full(len(rows), views))
            parts["z_p"].append(view_latent(model, points, table)[None])
            parts["crop"].append(crop)
            parts["mask"].append(mask)
            parts["T_model_hand"].append(s["T_model_hand"][rows])
            parts["points"].append(points[None])
            parts["planes"].append(np.asarray(table, dtype=np.float64)[None])
            for name, key in (("success", "success"), ("kept", "kept"), ("source", "source")):
                parts[name].append(s[key][rows])
            parts["obj"].append(np.full(len(rows), o))
            views += 1
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    return Examples(**arrays, object_ids=[s["object_id"] for s in shards])


class GraspEvaluatorNet(nn.Module):
    """logit (N,) of grasps of one cloud: grasp (N, 16), z_p (1 | N, D), crop (N, K, 3), mask
    (N, K); the design decides which inputs it reads."""

    def __init__(self, design: str, point_dim: int, hidden: int):
        super().__init__()
        self.design = design
        self.point_dim = point_dim
        self.grasp = nn.Sequential(
            nn.Linear(hand_crop.GRASP_FEATURES, hidden), nn.ReLU(), nn.Linear(hidden, hidden)
        )
        if design in ("latent", "both"):
            self.latent = nn.Linear(point_dim, hidden)
        if design in ("crop", "both"):
            # per point [x, y, z, filled]; ReLU features ≥ 0, so an empty slot's 0 never wins
            self.points = nn.Sequential(nn.Linear(4, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU())
            self.pooled = nn.Linear(64 + 1, hidden)
        self.head = nn.Sequential(
            nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)
        )

    def forward(self, grasp: Tensor, z_p: Tensor, crop: Tensor, mask: Tensor) -> Tensor:
        h = self.grasp(grasp)
        if self.design in ("latent", "both"):
            h = h + self.latent(z_p)  # (1, H) broadcasts over one cloud's grasps
        if self.design in ("crop", "both"):
            m = mask.unsqueeze(-1)
            f = self.points(torch.cat([crop, m], dim=-1)) * m
            filled = mask.mean(dim=1, keepdim=True)
            h = h + self.pooled(torch.cat([f.amax(dim=1), filled], dim=-1))
        return self.head(h).squeeze(-1)


def _batch(ex: Examples, idx: np.ndarray) -> tuple[Tensor, ...]:
    return (
        torch.from_numpy(ex.grasp[idx]),
        torch.from_numpy(ex.z_p[ex.view[idx]]),
        torch.from_numpy(ex.crop[idx]),
        torch.from_numpy(ex.mask[idx]),
    )


def predict_logits(net: GraspEvaluatorNet, ex: Examples, idx: np.ndarray) -> np.ndarray:
    """The network's logits (len(idx),) in eval mode."""
    net.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(idx), 4096):
            out.append(net(*_batch(ex, idx[start : start + 4096])).numpy())
    return np.concatenate(out) if out else np.zeros(0)


def train_network(
    ex: Examples, idx: np.ndarray, cfg: EvaluatorConfig
) -> tuple[GraspEvaluatorNet, list[float]]:
    """Class-balanced BCE on the grasps idx; returns the network and the loss per epoch."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = GraspEvaluatorNet(cfg.design, ex.z_p.shape[1], cfg.hidden)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * math.ceil(len(idx) / cfg.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps)
    y = ex.success[idx]
    pos_weight = torch.tensor((~y).sum() / max(y.sum(), 1), dtype=torch.float32)
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    history = []
    for _ in tqdm(range(cfg.epochs), desc=f"evaluator ({cfg.design})", unit="epoch"):
        net.train()
        total, count = 0.0, 0
        perm = idx[rng.permutation(len(idx))]
        for start in range(0, len(perm), cfg.batch_size):
            b = perm[start : start + cfg.batch_size]
            loss = loss_fn(net(*_batch(ex, b)), torch.from_numpy(ex.success[b].astype(np.float32)))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss) * len(b)
            count += len(b)
        history.append(total / count)
    return net.eval(), history


def fit_platt(logits: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    """(a, b) minimising the log-loss of σ(a · logit + b) (Newton's method on two parameters)."""
    x = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels, dtype=np.float64)
    if len(x) == 0 or y.min() == y.max():
        raise ValueError("calibration needs both successes and failures")
    a, b = 1.0, 0.0
    for _ in range(100):
        p = sigmoid(a * x + b)
        g = np.array([np.sum((p - y) * x), np.sum(p - y)])
        w = p * (1 - p) + 1e-12
        H = np.array([[np.sum(w * x * x), np.sum(w * x)], [np.sum(w * x), np.sum(w)]])
        step = np.linalg.solve(H + 1e-9 * np.eye(2), g)
        a, b = a - step[0], b - step[1]
        if np.abs(step).max() < 1e-10:
            break
    return float(a), float(b)


def expected_calibration_error(
    probability: np.ndarray, labels: np.ndarray, bins: int = 10
) -> tuple[float, list[dict[str, float]]]:
    """ECE over equal-width bins of P, and the reliability rows {p_mean, success, count}."""
    p = np.asarray(probability, dtype=np.float64)
    y = np.asarray(labels, dtype=np.float64)
    which = np.minimum((p * bins).astype(int), bins - 1)
    ece, rows = 0.0, []
    for k in range(bins):
        m = which == k
        if not m.any():
            continue
        ece += m.mean() * abs(p[m].mean() - y[m].mean())
        rows.append(
            {"p_mean": float(p[m].mean()), "success": float(y[m].mean()), "count": int(m.sum())}
        )
    return float(ece), rows


def average_precision(score: np.ndarray, labels: np.ndarray) -> float:
    """Area under the precision–recall curve (mean precision at each success, best first)."""
    y = np.asarray(labels, dtype=bool)[np.argsort(-np.asarray(score), kind="stable")]
    if not y.any():
        return float("nan")
    precision = np.cumsum(y) / np.arange(1, len(y) + 1)
    return float(precision[y].mean())


def ranking_metrics(
    ex: Examples, idx: np.ndarray, scores: dict[str, np.ndarray]
) -> list[dict[str, Any]]:
    """Per score: over the views of the grasps idx, top-1 / top-5 / top-10 success of the ranked
    list, the list's mean, and the mean average precision. scores[name]: (len(idx),)."""
    rows = []
    by_view = [
        idx_pos
        for idx_pos in np.split(np.arange(len(idx)), np.flatnonzero(np.diff(ex.view[idx])) + 1)
    ]
    for name, score in scores.items():
        values = []
        for pos in by_view:
            ok = ex.success[idx[pos]]
            order = np.argsort(-score[pos], kind="stable")
            values.append(
                (
                    ok[order[0]],
                    ok[order[:5]].mean(),
                    ok[order[:10]].mean(),
                    ok.mean(),
                    average_precision(score[pos], ok),
                )
            )
        a = np.array(values, dtype=float)
        rows.append(
            {
                "score": name,
                "views": len(a),
                "top1": float(a[:, 0].mean()),
                "top5": float(a[:, 1].mean()),
                "top10": float(a[:, 2].mean()),
                "mean": float(a[:, 3].mean()),
                "ap": float(np.nanmean(a[:, 4])),
            }
        )
    return rows


# the graph's inputs per design (the service feeds these names)
GRAPH_INPUTS = {
    "latent": ["grasp", "z_p"],
    "crop": ["grasp", "crop", "mask"],
    "both": ["grasp", "z_p", "crop", "mask"],
}


class _LatentGraph(nn.Module):
    def __init__(self, net: GraspEvaluatorNet):
        super().__init__()
        self.net = net

    def forward(self, grasp: Tensor, z_p: Tensor) -> Tensor:
        empty = grasp[:, :1, None]  # unused by this design
        return self.net(grasp, z_p, empty, empty[..., 0])


class _CropGraph(nn.Module):
    def __init__(self, net: GraspEvaluatorNet):
        super().__init__()
        self.net = net

    def forward(self, grasp: Tensor, crop: Tensor, mask: Tensor) -> Tensor:
        return self.net(grasp, grasp[:1, :1], crop, mask)


class _BothGraph(nn.Module):
    def __init__(self, net: GraspEvaluatorNet):
        super().__init__()
        self.net = net

    def forward(self, grasp: Tensor, z_p: Tensor, crop: Tensor, mask: Tensor) -> Tensor:
        return self.net(grasp, z_p, crop, mask)


def example_graph_inputs(design: str, point_dim: int, crop_points: int, n: int = 7) -> tuple:
    gen = torch.Generator().manual_seed(0)
    named = {
        "grasp": torch.randn(n, hand_crop.GRASP_FEATURES, generator=gen),
        "z_p": torch.randn(1, point_dim, generator=gen),
        "crop": torch.randn(n, crop_points, 3, generator=gen),
        "mask": (torch.rand(n, crop_points, generator=gen) > 0.3).float(),
    }
    return tuple(named[k] for k in GRAPH_INPUTS[design])


def export_evaluator(
    net: GraspEvaluatorNet, cfg: EvaluatorConfig, record: dict[str, Any], path: Path
) -> None:
    """net → ONNX at path (dynamic grasp count; z_p one cloud's (1, D)), with `record` (the
    evaluator's metadata: design, inputs, crop, calibration, generator digest, figures) under
    EVALUATOR_KEY in its metadata_props."""
    from gdn_train.export import write_onnx

    wrapper = {"latent": _LatentGraph, "crop": _CropGraph, "both": _BothGraph}[cfg.design](net)
    args = example_graph_inputs(cfg.design, net.point_dim, cfg.crop_points)
    dim = torch.export.Dim("grasps", min=1, max=100_000)
    names = GRAPH_INPUTS[cfg.design]
    dynamic = tuple(None if k == "z_p" else {0: dim} for k in names)
    metadata = {EVALUATOR_KEY: json.dumps(record, sort_keys=True)}
    write_onnx(wrapper.eval(), args, names, ["logit"], dynamic, Path(path), metadata)
