"""Fit the Franka Panda hand's collision spheres to the URDF's collision meshes; bake their hulls.

`gdn gripper fit` runs `write_gripper_json`, which rewrites `assets/panda_gripper.json`, the one
definition of the gripper that `gdn_core.gripper` loads, and `write_hull_json`, which rewrites
`assets/panda_hull.json`: the convex-hull vertices of the hand's and a finger's collision mesh
(the exact geometry PyBullet collides, less its 1 mm convex margin). Everything here reads
pybullet_data's `franka_panda/panda.urdf` itself (joint origins, axes, limits, collision origins,
mesh files), so the posed meshes below are an implementation independent of `gdn_core.gripper`'s
forward kinematics, and the tests compare the two.

Fitting, per part (the hand first, then one finger; the right finger is the left one mirrored):
1. sample the collision mesh's surface, area-uniform and seeded;
2. candidate centres on a regular grid inside the mesh; each candidate takes the largest radius
   that keeps the sphere inside the mesh's bounding box grown by `bbox_margin` (the tightness
   bound);
3. pick the fewest candidates that cover `target_coverage` of the samples, a partial set cover
   solved exactly as a MILP (HiGHS via scipy), then swap each pick for the candidate that sticks
   out least beyond the mesh while the cover holds;
4. shrink each chosen sphere to what the samples only it covers need, plus `shrink_slack`.
The finger bases sit inside the hand, so finger samples that the hand's spheres cover at every
opening (both fingers) count as covered when the finger is fitted.

trimesh and scipy are imported inside the functions: `gdn_core` stays NumPy-only at import.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gdn_core.digest import file_sha256

if TYPE_CHECKING:
    import trimesh
    from scipy import sparse

ASSET_PATH = Path(__file__).parent / "assets" / "panda_gripper.json"
HULL_ASSET_PATH = Path(__file__).parent / "assets" / "panda_hull.json"
GRIPPER_NAME = "panda_hand"
HULL_NAME = "panda_hull"
_URDF = "franka_panda/panda.urdf"
_PARTS = ("hand", "left", "right")
_LINKS = {"hand": "panda_hand", "left": "panda_leftfinger", "right": "panda_rightfinger"}
_JOINTS = {"left": "panda_finger_joint1", "right": "panda_finger_joint2"}
_GRASP_TARGET_JOINT = "panda_grasptarget_hand"


@dataclass(frozen=True)
class FitParams:
    """Parameters of the sphere fit (recorded in the JSON)."""

    hand_points: int = 10000  # surface samples the hand's cover is solved on
    finger_points: int = 4000
    hand_grid: float = 0.003  # m, spacing of candidate centres
    finger_grid: float = 0.002
    bbox_margin: float = 0.0049  # m, spheres stay inside each mesh's bounding box grown by this
    target_coverage: float = 0.993  # of the fit samples; the test asks ≥ 0.98 of fresh samples
    shrink_slack: float = 0.001  # m, kept beyond the farthest sample a sphere alone covers
    finger_widths: int = 17  # openings in [0, open width] the hand must cover a finger sample at
    seed: int = 0
    check_points: int = 20000  # fresh samples per posed mesh for the recorded coverage
    check_widths: tuple[float, ...] = (0.0, 0.04, 0.08)
    time_limit_s: float = 600.0  # per MILP; reached only if HiGHS stalls


@dataclass(frozen=True)
class PandaHandURDF:
    """The hand as the URDF states it: meshes and transforms, in metres.

    `T_hand_joint[side]` is a finger joint's origin in panda_hand, `axis[side]` its unit axis in
    that origin frame, `T_link_mesh[part]` a link's collision origin (the mesh in the link frame).
    """

    hand_mesh: Path
    finger_mesh: Path
    T_hand_joint: dict[str, np.ndarray]
    axis: dict[str, np.ndarray]
    T_link_mesh: dict[str, np.ndarray]
    max_finger_travel: float
    grasp_centre: np.ndarray

    @property
    def open_width(self) -> float:
        return 2.0 * self.max_finger_travel

    def T_hand_mesh(self, part: str, width: float) -> np.ndarray:
        """(4, 4) pose in panda_hand of `part`'s collision mesh at opening `width` (m)."""
        if part == "hand":
            return self.T_link_mesh["hand"]
        slide = np.eye(4)
        slide[:3, 3] = 0.5 * width * self.axis[part]
        return self.T_hand_joint[part] @ slide @ self.T_link_mesh[part]


def _rpy_xyz_to_transform(origin: ET.Element | None) -> np.ndarray:
    """URDF <origin rpy xyz> → (4, 4); R = Rz(yaw) Ry(pitch) Rx(roll), as the URDF spec fixes."""
    T = np.eye(4)
    if origin is None:
        return T
    roll, pitch, yaw = (float(v) for v in origin.get("rpy", "0 0 0").split())
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    )  # fmt: skip
    T[:3, :3] = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    T[:3, 3] = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    return T


def read_panda_urdf() -> PandaHandURDF:
    """Parse pybullet_data's franka_panda/panda.urdf for the hand and its two fingers."""
    import pybullet_data

    urdf = Path(pybullet_data.getDataPath()) / _URDF
    root = ET.parse(urdf).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    meshes, T_link_mesh = {}, {}
    for part, name in _LINKS.items():
        collision = links[name].find("collision")
        filename = collision.find("geometry/mesh").get("filename").removeprefix("package://")
        meshes[part] = urdf.parent / filename
        T_link_mesh[part] = _rpy_xyz_to_transform(collision.find("origin"))
    if meshes["left"] != meshes["right"]:
        raise ValueError(f"{urdf}: the two fingers use different collision meshes")
    T_hand_joint, axis, upper = {}, {}, []
    for side, name in _JOINTS.items():
        joint = joints[name]
        if joint.get("type") != "prismatic" or joint.find("parent").get("link") != "panda_hand":
            raise ValueError(f"{urdf}: {name} is not a prismatic joint on panda_hand")
        T_hand_joint[side] = _rpy_xyz_to_transform(joint.find("origin"))
        axis[side] = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
        upper.append(float(joint.find("limit").get("upper")))
    if upper[0] != upper[1]:
        raise ValueError(f"{urdf}: the finger joints have different travel {upper}")
    grasp = _rpy_xyz_to_transform(joints[_GRASP_TARGET_JOINT].find("origin"))
    return PandaHandURDF(
        hand_mesh=meshes["hand"],
        finger_mesh=meshes["left"],
        T_hand_joint=T_hand_joint,
        axis=axis,
        T_link_mesh=T_link_mesh,
        max_finger_travel=upper[0],
        grasp_centre=grasp[:3, 3],
    )


def load_collision_mesh(path: Path) -> trimesh.Trimesh:
    """A collision .obj as one watertight body (the files repeat each vertex once per face)."""
    import trimesh

    mesh = trimesh.load(path, force="mesh")
    mesh.merge_vertices()
    if not mesh.is_watertight:
        raise ValueError(f"{path} is not watertight after merging vertices")
    return mesh


def _check_width(width: float, urdf: PandaHandURDF) -> None:
    if not 0.0 <= width <= urdf.open_width:
        raise ValueError(f"width must lie in [0, {urdf.open_width}] m, got {width}")


def panda_gripper_parts(width: float) -> tuple[trimesh.Trimesh, trimesh.Trimesh, trimesh.Trimesh]:
    """The hand, left and right finger collision meshes at opening `width` (m), in panda_hand.

    Each part is a watertight, (near-)convex body; the finger bases overlap the hand.
    """
    urdf = read_panda_urdf()
    _check_width(width, urdf)
    hand, finger = load_collision_mesh(urdf.hand_mesh), load_collision_mesh(urdf.finger_mesh)
    parts = []
    for part, mesh in zip(_PARTS, (hand, finger, finger), strict=True):
        posed = mesh.copy()
        posed.apply_transform(urdf.T_hand_mesh(part, width))
        parts.append(posed)
    return tuple(parts)


def panda_gripper_mesh(width: float) -> trimesh.Trimesh:
    """Hand and both fingers' collision meshes at opening `width` (m), in the panda_hand frame.

    The three bodies are concatenated, not merged: the finger bases lie inside the hand, so a
    ray-parity inside test on the whole mesh is wrong there; test containment per part
    (`panda_gripper_parts`) when it matters.
    """
    import trimesh

    return trimesh.util.concatenate(list(panda_gripper_parts(width)))


def surface_points(mesh: trimesh.Trimesh, count: int, seed: int) -> np.ndarray:
    """(count, 3) points uniform in area on the mesh surface."""
    import trimesh

    return trimesh.sample.sample_surface(mesh, count, seed=seed)[0]


def convex_depth(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(n,) distance from points (n, 3) inside the mesh's convex hull to its boundary (< 0 outside).

    Exact inside a convex body: the nearest boundary point lies on the nearest face plane.
    """
    from scipy.spatial import ConvexHull

    equations = ConvexHull(mesh.vertices).equations  # unit normal n, offset d: n·x + d ≤ 0 inside
    return -(points @ equations[:, :3].T + equations[:, 3]).max(axis=1)


def sphere_candidates(
    mesh: trimesh.Trimesh, step: float, bbox_margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate spheres on a grid inside the mesh, each as large as the grown bounding box allows.

    Returns centres (C, 3), radii (C,) and protrusions (C,): how far each sphere reaches beyond the
    mesh's convex hull (its radius minus the centre's depth).
    """
    lo, hi = mesh.bounds
    # centred on the box, so that a symmetric mesh gets candidates on its symmetry planes
    half = np.floor(0.5 * (hi - lo) / step).astype(int)
    axes = [0.5 * (lo[i] + hi[i]) + step * np.arange(-half[i], half[i] + 1) for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    depth = convex_depth(mesh, centres)
    centres, depth = centres[depth > 0.0], depth[depth > 0.0]
    radii = np.minimum(centres - (lo - bbox_margin), (hi + bbox_margin) - centres).min(axis=1)
    return centres, radii, radii - depth


def cover_matrix(centres: np.ndarray, radii: np.ndarray, points: np.ndarray) -> sparse.csr_matrix:
    """(C, N) sparse 0/1: sphere c (centres (C, 3), radii (C,)) contains point n (points (N, 3))."""
    from scipy import sparse

    rows, cols = [], []
    for start in range(0, len(centres), 256):  # chunks keep the dense distance block small
        d = np.linalg.norm(centres[start : start + 256, None] - points[None], axis=-1)
        r, c = np.nonzero(d <= radii[start : start + 256, None])
        rows.append(r + start)
        cols.append(c)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    data = np.ones(len(rows))
    return sparse.csr_matrix((data, (rows, cols)), shape=(len(centres), len(points)))


def choose_spheres(
    cover: sparse.csr_matrix, target: float, free: np.ndarray, time_limit_s: float
) -> np.ndarray:
    """Indices of the fewest candidates covering ≥ target of the points; the MILP's optimum.

    Args:
        cover: (C, N) candidate c contains point n.
        target: fraction of the N points to cover.
        free: (N,) points that count as covered already.
        time_limit_s: HiGHS time limit; a stop short of optimal is an error.
    """
    from scipy import sparse
    from scipy.optimize import Bounds, LinearConstraint, milp

    n_cand = cover.shape[0]
    todo = cover[:, ~free]
    n_todo = todo.shape[1]
    # x_c ∈ {0, 1} picks candidate c; y_n ∈ [0, 1] with y_n ≤ Σ_c cover[c, n] x_c is 1 only for
    # covered points, so y needs no integrality.
    covered = LinearConstraint(sparse.hstack([-todo.T, sparse.eye(n_todo)]), -np.inf, 0.0)
    count = LinearConstraint(
        np.r_[np.zeros(n_cand), np.ones(n_todo)][None], _needed(target, free), np.inf
    )
    result = milp(
        np.r_[np.ones(n_cand), np.zeros(n_todo)],
        constraints=[covered, count],
        integrality=np.r_[np.ones(n_cand), np.zeros(n_todo)],
        bounds=Bounds(0.0, 1.0),
        options={"time_limit": time_limit_s},
    )
    if result.status != 0:
        raise RuntimeError(f"sphere cover MILP did not reach its optimum: {result.message}")
    return np.flatnonzero(result.x[:n_cand] > 0.5)


def _needed(target: float, free: np.ndarray) -> int:
    """How many of the points not free must be covered to cover target of all."""
    return int(np.ceil(target * len(free))) - int(free.sum())


def swap_to_tighter(
    cover: sparse.csr_matrix,
    chosen: np.ndarray,
    protrusion: np.ndarray,
    target: float,
    free: np.ndarray,
) -> np.ndarray:
    """Replace each chosen sphere, in turn, by the least-protruding candidate that keeps the cover.

    Among the many covers of minimal size the MILP returns an arbitrary one; this moves it toward
    spheres that stick out less beyond the mesh, keeping both the count and ≥ target coverage.

    Args:
        cover: (C, N); chosen: (S,) candidate indices; protrusion: (C,); free: (N,).
    Returns:
        (S,) candidate indices.
    """
    chosen = chosen.copy()
    needed = _needed(target, free)
    counts = np.asarray(cover[chosen].sum(axis=0)).ravel()
    for i in range(len(chosen)):
        s = chosen[i]
        without = counts - cover[s].toarray().ravel()
        open_points = ((without == 0) & ~free).astype(float)
        have = int(((without > 0) & ~free).sum())
        fits = (cover @ open_points >= needed - have) & (protrusion < protrusion[s])
        if fits.any():
            chosen[i] = np.flatnonzero(fits)[np.argmin(protrusion[fits])]
            counts = without + cover[chosen[i]].toarray().ravel()
    return chosen


def shrink_radii(
    centres: np.ndarray, radii: np.ndarray, points: np.ndarray, free: np.ndarray, slack: float
) -> np.ndarray:
    """Shrink each sphere, in order, to the farthest point it alone covers plus slack.

    No point covered before is uncovered: the points a sphere shares stay with the others, and the
    others are shrunk later only against what is theirs alone by then.

    Args:
        centres: (S, 3); radii: (S,); points: (N, 3); free: (N,) points not needing cover.
    Returns:
        (S,) radii, each ≤ its input.
    """
    radii = radii.copy()
    dist = np.linalg.norm(points[:, None] - centres[None], axis=-1)
    for s in range(len(radii)):
        inside = dist <= radii
        alone = inside[:, s] & ~free & (inside.sum(axis=1) == 1)
        needed = dist[alone, s].max() + slack if alone.any() else 0.0
        radii[s] = min(radii[s], needed)
    return radii


def _spheres_in_hand(
    spheres: dict[str, np.ndarray], urdf: PandaHandURDF, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """All spheres at opening width in panda_hand: centres (S, 3), radii (S,). Mesh-frame input."""
    centres, radii = [], []
    for part in _PARTS:
        s = spheres["hand" if part == "hand" else "finger"]
        T = urdf.T_hand_mesh(part, width)
        centres.append(s[:, :3] @ T[:3, :3].T + T[:3, 3])
        radii.append(s[:, 3])
    return np.concatenate(centres), np.concatenate(radii)


def _covered(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    return (np.linalg.norm(points[:, None] - centres[None], axis=-1) <= radii).any(axis=1)


def _fit_part(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    free: np.ndarray,
    step: float,
    params: FitParams,
) -> np.ndarray:
    """(S, 4) spheres [x, y, z, r] in the mesh frame covering target_coverage of points."""
    centres, radii, protrusion = sphere_candidates(mesh, step, params.bbox_margin)
    cover = cover_matrix(centres, radii, points)
    chosen = choose_spheres(cover, params.target_coverage, free, params.time_limit_s)
    chosen = swap_to_tighter(cover, chosen, protrusion, params.target_coverage, free)
    radii = shrink_radii(centres[chosen], radii[chosen], points, free, params.shrink_slack)
    # µm rounding keeps the JSON readable; rounding radii up keeps every covered sample covered.
    return np.c_[np.round(centres[chosen], 6), np.ceil(radii * 1e6) / 1e6]


def _mesh_source(urdf: PandaHandURDF) -> dict[str, str]:
    """The URDF and its hand / finger collision meshes (names and sha256) an asset was fitted to."""
    return {
        "urdf": _URDF,
        "hand_collision_mesh": urdf.hand_mesh.name,
        "hand_collision_mesh_sha256": file_sha256(urdf.hand_mesh),
        "finger_collision_mesh": urdf.finger_mesh.name,
        "finger_collision_mesh_sha256": file_sha256(urdf.finger_mesh),
    }


def _fit_stats(
    spheres: dict[str, np.ndarray], urdf: PandaHandURDF, params: FitParams, fit_coverage: dict
) -> dict[str, Any]:
    """Coverage of fresh samples on each posed mesh, and how far the spheres reach out."""
    meshes = {"hand": load_collision_mesh(urdf.hand_mesh)}
    meshes["finger"] = load_collision_mesh(urdf.finger_mesh)
    coverage: dict[str, dict[str, float]] = {part: {} for part in _PARTS}
    for width in params.check_widths:
        centres, radii = _spheres_in_hand(spheres, urdf, width)
        for k, part in enumerate(_PARTS):
            mesh = meshes["hand" if part == "hand" else "finger"]
            pts = surface_points(mesh, params.check_points, seed=params.seed + 1 + k)
            T = urdf.T_hand_mesh(part, width)
            pts = pts @ T[:3, :3].T + T[:3, 3]
            coverage[part][f"{width:.3f}"] = round(float(_covered(pts, centres, radii).mean()), 5)
    excess, protrusion = {}, {}
    for name, mesh in meshes.items():
        s = spheres[name]
        lo, hi = mesh.bounds
        reach = np.maximum(lo - (s[:, :3] - s[:, 3:]), (s[:, :3] + s[:, 3:]) - hi)
        excess[name] = round(float(reach.max()) * 1e3, 3)
        protrusion[name] = round(float((s[:, 3] - convex_depth(mesh, s[:, :3])).max()) * 1e3, 3)
    return {
        "num_spheres": {"hand": len(spheres["hand"]), "finger": len(spheres["finger"])},
        "fit_sample_coverage": fit_coverage,
        "check_sample_coverage": coverage,
        "max_bbox_excess_mm": excess,
        "max_protrusion_beyond_convex_hull_mm": protrusion,
    }


def _rounded(a: np.ndarray, decimals: int = 9) -> list:
    return (np.round(np.asarray(a, dtype=float), decimals) + 0.0).tolist()  # + 0.0 drops -0.0


def fit_panda_gripper(params: FitParams | None = None) -> dict[str, Any]:
    """Fit the spheres and return the JSON payload that `gdn_core.gripper` reads."""
    params = params or FitParams()
    urdf = read_panda_urdf()
    for side in ("left", "right"):
        # gdn_core.gripper applies the joints as pure translations of the joint origin
        if not np.allclose(urdf.T_hand_joint[side][:3, :3], np.eye(3)):
            raise ValueError(f"{side} finger joint origin is rotated; the JSON format has no room")
    if not np.allclose(urdf.T_link_mesh["hand"], np.eye(4)):
        raise ValueError("the hand's collision origin is not the identity")
    hand = load_collision_mesh(urdf.hand_mesh)
    finger = load_collision_mesh(urdf.finger_mesh)

    hand_pts = surface_points(hand, params.hand_points, seed=params.seed)
    hand_free = np.zeros(len(hand_pts), dtype=bool)
    hand_spheres = _fit_part(hand, hand_pts, hand_free, params.hand_grid, params)

    finger_pts = surface_points(finger, params.finger_points, seed=params.seed)
    finger_free = np.ones(len(finger_pts), dtype=bool)
    for width in np.linspace(0.0, urdf.open_width, params.finger_widths):
        for side in ("left", "right"):
            T = urdf.T_hand_mesh(side, width)
            pts = finger_pts @ T[:3, :3].T + T[:3, 3]
            finger_free &= _covered(pts, hand_spheres[:, :3], hand_spheres[:, 3])
    finger_spheres = _fit_part(finger, finger_pts, finger_free, params.finger_grid, params)
    spheres = {"hand": hand_spheres, "finger": finger_spheres}
    finger_covered = _covered(finger_pts, finger_spheres[:, :3], finger_spheres[:, 3])
    fit_coverage = {
        "hand": round(float(_covered(hand_pts, hand_spheres[:, :3], hand_spheres[:, 3]).mean()), 5),
        "finger_with_hand": round(float((finger_free | finger_covered).mean()), 5),
        "finger_points_always_in_hand_spheres": round(float(finger_free.mean()), 5),
    }

    # Finger geometry is stored in the left-finger link frame; the right finger's geometry is the
    # left one's mapped by T_right_mesh · T_left_mesh⁻¹ (the URDF's rpy = 0 0 π).
    T_left_mesh, T_right_mesh = urdf.T_link_mesh["left"], urdf.T_link_mesh["right"]
    right_from_left = T_right_mesh @ np.linalg.inv(T_left_mesh)
    if not np.allclose(right_from_left[:3, 3], 0.0):
        raise ValueError("the right finger's geometry is not a pure rotation of the left one's")
    finger_link = np.c_[finger_spheres[:, :3] @ T_left_mesh[:3, :3].T + T_left_mesh[:3, 3],
                        finger_spheres[:, 3]]  # fmt: skip
    joint_origin = urdf.T_hand_joint["left"][:3, 3]
    if not np.allclose(urdf.T_hand_joint["right"][:3, 3], joint_origin):
        raise ValueError("the finger joints have different origins")
    tip_z = urdf.grasp_centre[2] - joint_origin[2]
    finger_top = float((finger.vertices @ T_left_mesh[:3, :3].T + T_left_mesh[:3, 3])[:, 2].max())
    lo, hi = finger.bounds
    return {
        "name": GRIPPER_NAME,
        "description": "Franka Panda hand (pybullet_data franka_panda/panda.urdf): collision "
        "spheres, control points and constants. Hand geometry is in the panda_hand frame (+z "
        "approach, fingers along ±y); finger geometry is in the panda_leftfinger link frame and "
        "maps to the right finger by right_from_left. A finger at opening w sits at joint_origin "
        "+ (w/2)·axis in panda_hand.",
        "source": _mesh_source(urdf),
        "constants": {
            "open_width": urdf.open_width,
            "max_finger_travel": urdf.max_finger_travel,
            "finger_joint_z": float(joint_origin[2]),
            "grasp_centre_z": float(urdf.grasp_centre[2]),
        },
        "finger_kinematics": {
            "joint_origin": _rounded(joint_origin),
            "left_axis": _rounded(urdf.axis["left"]),
            "right_axis": _rounded(urdf.axis["right"]),
            "right_from_left": _rounded(right_from_left[:3, :3]),
        },
        "hand_spheres": _rounded(hand_spheres, 6),
        "finger_spheres": _rounded(finger_link, 6),
        "control_points": {
            "description": "Contact-GraspNet-like: the hand origin on the approach axis, each "
            "finger's inner face at the finger joint height (base) and at the grasp-centre height "
            "(tip). Finger points are in the left-finger link frame.",
            "order": ["hand_base", "left_base", "right_base", "left_tip", "right_tip"],
            "hand_base": [0.0, 0.0, 0.0],
            "finger_base": [0.0, 0.0, 0.0],
            "finger_tip": _rounded([0.0, 0.0, tip_z]),
        },
        "closing_region": {
            "description": "Box in panda_hand swept by the fingers' inner faces when closing: "
            "x over the finger's width, z from the palm to the finger tips, |y| ≤ w/2.",
            "x": _rounded([lo[0], hi[0]], 6),
            "z": _rounded([float(hand.bounds[1, 2]), joint_origin[2] + finger_top], 6),
        },
        "fit": {
            "method": "per part: area-uniform surface samples; candidate centres on a grid inside "
            "the mesh, radius the largest keeping the sphere within the mesh bounding box + "
            "bbox_margin; fewest spheres covering target_coverage of the samples (exact partial "
            "set-cover MILP, HiGHS), each then swapped for the least-protruding candidate that "
            "keeps the cover; each sphere shrunk to the farthest sample it alone covers + "
            "shrink_slack. Finger samples covered "
            "by the hand's spheres at every opening count as covered.",
            "params": asdict(params),
            "stats": _fit_stats(spheres, urdf, params, fit_coverage),
        },
    }


def _format_json(payload: dict[str, Any]) -> str:
    """Indented JSON with each innermost list (a point, a sphere) on one line."""
    text = json.dumps(payload, indent=2, ensure_ascii=False)

    def one_line(match: re.Match) -> str:
        return "[" + re.sub(r",\s+", ", ", match[1]) + "]"

    return re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", one_line, text)


def write_gripper_json(path: Path = ASSET_PATH, params: FitParams | None = None) -> dict[str, Any]:
    """Fit the spheres and write the gripper JSON to path; returns the payload."""
    payload = fit_panda_gripper(params)
    path.write_text(_format_json(payload) + "\n")
    return payload


def convex_hull_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """(V, 3) the vertices of the mesh's convex hull, in the mesh's vertex order."""
    from scipy.spatial import ConvexHull

    return mesh.vertices[ConvexHull(mesh.vertices).vertices]


def panda_hull() -> dict[str, Any]:
    """The JSON payload of `assets/panda_hull.json` that `gdn_core.gripper` reads.

    PyBullet collides each URDF collision .obj as the convex hull of its vertices grown by a 1 mm
    margin, so these vertices are the collision geometry itself, not an approximation of it.
    """
    urdf = read_panda_urdf()
    if not np.allclose(urdf.T_link_mesh["hand"], np.eye(4)):
        raise ValueError("the hand's collision origin is not the identity")
    T_left_mesh = urdf.T_link_mesh["left"]
    hand = convex_hull_vertices(load_collision_mesh(urdf.hand_mesh))
    finger = convex_hull_vertices(load_collision_mesh(urdf.finger_mesh))
    finger_link = finger @ T_left_mesh[:3, :3].T + T_left_mesh[:3, 3]
    return {
        "name": HULL_NAME,
        "description": "Convex-hull vertices of the Franka Panda hand's collision meshes "
        "(pybullet_data franka_panda/panda.urdf). Hand vertices are in the panda_hand frame; "
        "finger vertices in the panda_leftfinger link frame, posed for both fingers by "
        "panda_gripper.json's finger_kinematics. PyBullet collides these hulls grown by its "
        "1 mm convex margin.",
        "source": _mesh_source(urdf),
        "num_vertices": {"hand": len(hand), "finger": len(finger_link)},
        # 8 decimals (10 nm) keep every digit the .obj files state
        "hand_vertices": _rounded(hand, 8),
        "finger_vertices": _rounded(finger_link, 8),
    }


def write_hull_json(path: Path = HULL_ASSET_PATH) -> dict[str, Any]:
    """Write the hull JSON to path; returns the payload."""
    payload = panda_hull()
    path.write_text(_format_json(payload) + "\n")
    return payload
