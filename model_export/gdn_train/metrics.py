"""Metrics and report pieces of `gdn eval`: grasp-set EMD, collision test, tables and box plots.

The EMD follows the paper's evaluation (as in SE(3)-DiffusionFields): an optimal one-to-one
matching between two equal-size grasp sets, each pair costing its translation distance (m) plus
1 − cos of its relative rotation angle. Poses are `T_obj_hand` (n, 4, 4), see `gdn_data.candidates`.
Pure NumPy / SciPy / trimesh / matplotlib: no torch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import trimesh
from scipy.optimize import linear_sum_assignment

from gdn_data.candidates import CandidateParams, GripperPenetrationTest


def _check_poses(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (n, 4, 4), got {T.shape}")
    return T


def grasp_cost_matrix(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """Pairwise grasp costs (n, m) between poses T_a (n, 4, 4) and T_b (m, 4, 4).

    c_kl = ‖t_k − t_l‖ (m) + 1 − cos θ_kl, θ_kl the angle of R_kᵀ R_l; cos θ = (trace − 1) / 2,
    clipped to [−1, 1] so rounding on (near-)identical rotations cannot leave the domain.
    """
    T_a, T_b = _check_poses(T_a, "T_a"), _check_poses(T_b, "T_b")
    dist = np.linalg.norm(T_a[:, None, :3, 3] - T_b[None, :, :3, 3], axis=-1)
    # trace(R_kᵀ R_l) = Σ_ij R_k[i, j] R_l[i, j]: no (n, m, 3, 3) product needed
    trace = np.einsum("kij,lij->kl", T_a[:, :3, :3], T_b[:, :3, :3])
    cos = np.clip(0.5 * (trace - 1.0), -1.0, 1.0)
    return dist + (1.0 - cos)


def grasp_emd(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Earth mover's distance between equal-size grasp sets T_a, T_b (n, 4, 4), n ≥ 1.

    The mean cost of the optimal one-to-one matching under `grasp_cost_matrix`.
    """
    T_a, T_b = _check_poses(T_a, "T_a"), _check_poses(T_b, "T_b")
    if len(T_a) != len(T_b):
        raise ValueError(f"grasp sets differ in size: {len(T_a)} vs {len(T_b)}")
    if len(T_a) == 0:
        raise ValueError("grasp sets are empty")
    cost = grasp_cost_matrix(T_a, T_b)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def sample_equal_size(T: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n poses (n, 4, 4) drawn from T (m, 4, 4): without replacement if m ≥ n, else with.

    Brings a ground-truth set to the size of a generated one for `grasp_emd`.
    """
    T = _check_poses(T, "T")
    if len(T) == 0:
        raise ValueError("cannot resample an empty grasp set")
    if n < 1:
        raise ValueError(f"n must be ≥ 1, got {n}")
    return T[rng.choice(len(T), size=n, replace=len(T) < n)]


def open_gripper_collisions(
    mesh: trimesh.Trimesh,
    T_obj_hand: np.ndarray,
    rng: np.random.Generator,
    params: CandidateParams | None = None,
) -> np.ndarray:
    """(n,) bool: where the open gripper at poses T_obj_hand (n, 4, 4) penetrates the mesh.

    The collision rate's per-grasp test, against the full object mesh. It runs the sampler's
    `GripperPenetrationTest` (params sets its surface sampling; rng draws the samples) with zero
    clearance: the sampler's `params.clearance` safety margin rejects near misses, but for the
    metric only real penetration counts.
    """
    T_obj_hand = _check_poses(T_obj_hand, "T_obj_hand")
    if len(T_obj_hand) == 0:
        return np.zeros(0, dtype=bool)
    test = GripperPenetrationTest(mesh, params or CandidateParams(), rng)
    return test(T_obj_hand, clearance=0.0)


def summarise(values: Sequence[float] | np.ndarray) -> dict[str, float | int]:
    """Mean, std (population, ddof 0) and count n of values (k,), NaN entries ignored.

    With no non-NaN value, mean and std are NaN and n is 0.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 1:
        raise ValueError(f"values must be 1-D, got shape {v.shape}")
    v = v[~np.isnan(v)]
    if len(v) == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": len(v)}


def markdown_table(
    rows: Sequence[Mapping[str, object]], columns: Sequence[tuple[str, str, str]]
) -> str:
    """A GitHub-markdown table: one line per row, columns given as (key, header, format spec).

    Each cell is `format(row[key], spec)` (spec like ".3f", or "" for str()); a missing key or
    None shows as "n/a". Pipes in cells are escaped so they cannot split a column.
    """
    if not columns:
        raise ValueError("markdown_table needs at least one column")

    def cell(row: Mapping[str, object], key: str, spec: str) -> str:
        value = row.get(key)
        text = "n/a" if value is None else format(value, spec)
        return text.replace("|", "\\|")

    lines = [
        "| " + " | ".join(header.replace("|", "\\|") for _, header, _ in columns) + " |",
        "|" + "|".join("---" for _ in columns) + "|",
    ]
    lines += ["| " + " | ".join(cell(r, k, s) for k, _, s in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def box_plot(groups: Mapping[str, Sequence[float]], ylabel: str, title: str, path: Path) -> Path:
    """Write a PNG with one box per group (method), its mean as a diamond, as the paper's figures.

    groups maps a method name to its per-object values (k,); NaN values are dropped, and a
    group left empty keeps its label with no box. Returns path (parent folders are created).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not groups:
        raise ValueError("box_plot needs at least one group")
    data = []
    for name, values in groups.items():
        v = np.asarray(values, dtype=float)
        if v.ndim != 1:
            raise ValueError(f"group {name!r} must be 1-D, got shape {v.shape}")
        data.append(v[~np.isnan(v)])
    if not any(len(v) for v in data):
        raise ValueError("box_plot groups hold no values")
    # A pyplot-free figure: no global state, safe to call from a runner's worker threads.
    fig = Figure(figsize=(max(4.0, 1.5 + 1.0 * len(data)), 4.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.boxplot(
        data,
        tick_labels=list(groups),
        showmeans=True,
        meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black"},
    )
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    # Rotated, right-anchored labels keep long method names (e.g. "GDN-Euclidean DDIM-10") apart.
    ax.tick_params(axis="x", labelrotation=30)
    for label in ax.get_xticklabels():
        label.set_horizontalalignment("right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path
