"""Antipodal grasp candidates on a mesh, with the open gripper checked against the real mesh.

A candidate is built the way ACRONYM's sampler builds them:
1. a point p1 on the surface with its outward normal n1;
2. a ray from p1 into the object along −n1, perturbed inside a friction cone, to the opposite
   surface p2 (first exit); reject if the contact is not antipodal at p2 too, or if the pair is
   wider than the opening allows;
3. the finger axis (hand +y) along p2 − p1, the approach axis (hand +z) at a random angle about it,
   and a few approach depths: the contact midpoint sits at hand z = GRASP_CENTRE_Z − depth;
4. reject candidates where the *open* gripper (0.08 m) penetrates the object mesh.

Poses are `T_obj_hand`: they map `panda_hand` frame points into the object frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import trimesh

from gdn_core import gripper
from gdn_core.gripper_fit import panda_gripper_parts


@dataclass(frozen=True)
class CandidateParams:
    """Parameters of the antipodal sampler (recorded in the dataset manifest)."""

    num_candidates: int = 1000
    # Half-angle of the ray perturbation and antipodal test: wider than the protocol's friction
    # cone (atan 0.5 = 26.6°) at the edges, so the labels see grasps that slip.
    friction_cone_deg: float = 25.0
    min_width: float = 0.002  # contact pairs closer than this are a sliver, not a grasp
    max_width: float = gripper.OPEN_WIDTH - 0.004  # leave the fingers room to approach
    depths: tuple[float, ...] = (0.0, 0.01, 0.02)  # contact midpoint at z = 0.105 − depth
    # Clearance the open gripper keeps from the object. PyBullet's contact margins make the
    # physics test see ~1–2 mm more penetration than the exact convex geometry does; without the
    # clearance ~15 % of the candidates would only come back labelled COLLISION.
    clearance: float = 0.0015
    surface_samples: int = 3000  # object points tested against the gripper's convex parts
    max_rounds: int = 30  # sampling rounds before giving up on a hard object

    def to_dict(self) -> dict:
        return asdict(self)


def object_parts(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """The watertight connected parts of an object mesh (ValueError if one is not watertight)."""
    parts = mesh.split(only_watertight=False)
    if not all(p.is_watertight for p in parts):
        raise ValueError("object mesh has a part that is not watertight")
    return list(parts)


def inside_object(parts: list[trimesh.Trimesh], points: np.ndarray) -> np.ndarray:
    """(n, 3) → (n,) bool: inside any part of the object."""
    inside = np.zeros(len(points), dtype=bool)
    for part in parts:
        lo, hi = part.bounds
        near = np.nonzero(np.all((points > lo) & (points < hi), axis=1))[0]
        if len(near):
            inside[near[part.contains(points[near])]] = True
    return inside


def _random_unit_perpendicular(axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors ⊥ to each row of axis (n, 3), uniform in angle about it."""
    helper = np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=(len(axis), 1))
    return np.cos(phi) * u + np.sin(phi) * v


def _perturb_in_cone(d: np.ndarray, half_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Directions uniform (in solid angle) within a cone of half_angle about each row of d."""
    cos_t = rng.uniform(np.cos(half_angle), 1.0, size=(len(d), 1))
    sin_t = np.sqrt(1.0 - cos_t**2)
    return cos_t * d + sin_t * _random_unit_perpendicular(d, rng)


def contact_pairs(
    mesh: trimesh.Trimesh,
    parts: list[trimesh.Trimesh],
    n: int,
    params: CandidateParams,
    rng: np.random.Generator,
):
    """Up to n antipodal contact pairs (p1, p2) on the outer surface of the mesh."""
    half = np.deg2rad(params.friction_cone_deg)
    p1, face = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    n1 = mesh.face_normals[face]
    # faces of one part buried inside another are not surface: drop points just outside them
    outer = ~inside_object(parts, p1 + 1e-4 * n1)
    p1, n1 = p1[outer], n1[outer]
    d = _perturb_in_cone(-n1, half, rng)
    origins = p1 + 1e-5 * d  # start just inside the surface so the ray does not hit p1 itself
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, d, multiple_hits=False)
    p2 = np.full_like(p1, np.nan)
    n2 = np.zeros_like(p1)
    p2[ray_idx] = locs
    n2[ray_idx] = mesh.face_normals[tri_idx]
    hit = ~np.isnan(p2[:, 0])
    width = np.linalg.norm(p2 - p1, axis=1)
    axis = (p2 - p1) / np.where(width > 0, width, 1.0)[:, None]
    # Antipodal at both ends: the line of action lies inside the friction cone of each normal.
    ok = hit & (width > params.min_width) & (width < params.max_width)
    ok &= np.sum(-n1 * axis, axis=1) >= np.cos(half)
    ok &= np.sum(n2 * axis, axis=1) >= np.cos(half)
    return p1[ok], p2[ok]


def grasps_from_contacts(
    p1: np.ndarray, p2: np.ndarray, depths: tuple[float, ...], rng: np.random.Generator
) -> np.ndarray:
    """Hand poses T_obj_hand (n·len(depths), 4, 4) closing on contact pairs (n, 3), (n, 3).

    The finger axis (hand +y) runs along p2 − p1; the approach (hand +z) is at a uniformly random
    angle about it; the contact midpoint lands at hand z = GRASP_CENTRE_Z − depth.
    """
    y = p2 - p1
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = _random_unit_perpendicular(y, rng)
    x = np.cross(y, z)
    centre = 0.5 * (p1 + p2)
    poses = []
    for depth in depths:
        T = np.tile(np.eye(4), (len(p1), 1, 1))
        T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
        T[:, :3, 3] = centre - (gripper.GRASP_CENTRE_Z - depth) * z
        poses.append(T)
    return np.concatenate(poses, axis=0)


class GripperPenetrationTest:
    """Does the open gripper penetrate a mesh? Checked both ways against the real meshes.

    - object surface points inside a convex collision part of the gripper (hand, fingers): catches
      thin object parts slicing through the gripper;
    - points inside the gripper's parts, inside the object: catches a part buried in the object.
    The Panda collision meshes are convex (hull volume = mesh volume), so the first test is exact
    up to the sampling density. Objects may be unions of overlapping watertight parts (no mesh
    booleans here), where ray-parity containment of the whole is wrong: containment is tested
    per part.
    """

    def __init__(self, mesh: trimesh.Trimesh, params: CandidateParams, rng: np.random.Generator):
        self.parts = object_parts(mesh)
        # Even surface samples miss thin edges and corners (a phone's edge cutting 3 mm into the
        # palm); the mesh's vertices sit exactly there, so they join the samples.
        samples = trimesh.sample.sample_surface_even(
            mesh, params.surface_samples, seed=int(rng.integers(2**31))
        )[0]
        vertices = np.unique(mesh.vertices, axis=0)
        if len(vertices) > params.surface_samples:
            vertices = vertices[rng.choice(len(vertices), params.surface_samples, replace=False)]
        self.object_points = np.concatenate([samples, vertices])
        parts = panda_gripper_parts(gripper.OPEN_WIDTH)
        hulls = [p.convex_hull for p in parts]
        # Halfspaces n·x ≤ c and box of each hull (fingers first: their boxes are small).
        self._parts_halfspaces = [
            (
                h.face_normals.astype(np.float32),
                np.sum(h.face_normals * h.triangles[:, 0], axis=1).astype(np.float32),
                h.bounds[0].astype(np.float32),
                h.bounds[1].astype(np.float32),
            )
            for h in (hulls[1], hulls[2], hulls[0])
        ]
        # A gripper part that crosses the object's surface contains object surface points (test 2);
        # one buried whole contains none, but then its inner points are inside the object: the
        # centroid and the hull's vertices pulled a quarter of the way towards it.
        self.gripper_points = np.concatenate(
            [np.vstack([h.centroid, 0.75 * h.vertices + 0.25 * h.centroid]) for h in hulls]
        )

    def __call__(self, T_obj_hand: np.ndarray, clearance: float = 0.0) -> np.ndarray:
        """(n, 4, 4) → (n,) bool: True where the open gripper comes closer to the object than
        `clearance` (m) or penetrates it (a negative clearance tolerates that much penetration)."""
        R, t = T_obj_hand[:, :3, :3], T_obj_hand[:, :3, 3]
        # 1. points inside the gripper's parts, in the object frame, inside the object
        g = self.gripper_points[None] @ np.swapaxes(R, 1, 2) + t[:, None]
        hit = inside_object(self.parts, g.reshape(-1, 3)).reshape(len(g), -1).any(axis=1)
        # 2. object surface points inside a part, in chunks of candidates to stay in cache. Each
        # part's box rejects most points before its halfspace tests; the fingers (small boxes)
        # go first so the hand (200 planes) only sees candidates that are still clear.
        todo = np.nonzero(~hit)[0]
        obj = self.object_points.astype(np.float32)
        for start in range(0, len(todo), 256):
            c = todo[start : start + 256]
            Rc, tc = R[c].astype(np.float32), t[c].astype(np.float32)
            pts = (obj[None] - tc[:, None]) @ Rc  # x_hand = Rᵀ (x − t), (k, m, 3)
            clear = np.ones(len(c), dtype=bool)
            for normals, offsets, lo, hi in self._parts_halfspaces:
                in_box = np.all((pts > lo - clearance) & (pts < hi + clearance), axis=2)
                rows, cols = np.nonzero(in_box & clear[:, None])
                if len(rows):
                    inside = np.all(pts[rows, cols] @ normals.T < offsets + clearance, axis=1)
                    clear[rows[inside]] = False
            hit[c[~clear]] = True
        return hit


def sample_antipodal_candidates(
    mesh: trimesh.Trimesh, rng: np.random.Generator, params: CandidateParams | None = None
) -> np.ndarray:
    """Collision-free antipodal candidates T_obj_hand (≤ num_candidates, 4, 4) on a mesh.

    Fewer than num_candidates come back only when max_rounds of sampling did not find them.
    """
    params = params or CandidateParams()
    test = GripperPenetrationTest(mesh, params, rng)
    found: list[np.ndarray] = []
    count, sampled, pairs, tested = 0, 0, 0, 0
    for _ in range(params.max_rounds):
        # Size each round by the yields seen so far (surface points → antipodal pairs → collision-
        # free grasps), so an easy object does not test 10× too many and a hard one still fills up.
        need = params.num_candidates - count
        pair_yield = max(pairs / sampled, 0.02) if sampled else 0.3
        free_rate = max(count / tested, 0.02) if tested else 0.5
        n = np.ceil(1.2 * need / free_rate / len(params.depths) / pair_yield)
        n = int(np.clip(n, 64, 20 * params.num_candidates))
        p1, p2 = contact_pairs(mesh, test.parts, n, params, rng)
        sampled += n
        pairs += len(p1)
        if len(p1) == 0:
            continue
        T = grasps_from_contacts(p1, p2, params.depths, rng)
        T = T[~test(T, clearance=params.clearance)]
        tested += len(p1) * len(params.depths)
        found.append(T)
        count += len(T)
        if count >= params.num_candidates:
            break
    if not found:
        return np.zeros((0, 4, 4))
    T = np.concatenate(found)
    keep = rng.permutation(len(T))[: params.num_candidates]
    return T[np.sort(keep)]
