"""The "random" category: a deterministic, plausibility-checked subset of
`pybullet_data/random_urdfs`."""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET

import numpy as np
import trimesh

from gdn_sim.objects.graspability import GRASP_WIDTH_LIMIT, graspable_width_ok

RANDOM_CATEGORY = "random"

# Plausibility limits applied to random_urdfs objects after the URDF's own scale.
RANDOM_MAX_EXTENT_RANGE = (0.05, 0.20)

RANDOM_MIN_EXTENT_MAX = GRASP_WIDTH_LIMIT

RANDOM_MIN_EXTENT_FLOOR = 0.005


def _pybullet_data_root() -> str:
    import pybullet_data

    return pybullet_data.getDataPath()


def _resolve(path: str) -> str:
    return path if os.path.isabs(path) else os.path.join(_pybullet_data_root(), path)


def _urdf_mesh_file_and_scale(urdf_path: str) -> tuple[str, np.ndarray]:
    """The collision mesh file and its <mesh scale> (3,) from a single-link URDF."""
    root = ET.parse(urdf_path).getroot()
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None:
        mesh = root.find(".//visual/geometry/mesh")
    if mesh is None:
        raise ValueError(f"{urdf_path} has no <mesh> geometry")
    scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
    return os.path.join(os.path.dirname(urdf_path), mesh.get("filename")), scale


def _load_obj(obj_path: str) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A Wavefront file's vertices and faces as they are (polygons fan-triangulated), and the
    index (F,) of the `o` block each face belongs to.

    The random_urdfs files hold several convex parts (`o` blocks), each closed over its own
    vertices, and the parts touch or overlap. Vertices are not merged: merging coincident
    vertices of different parts would join them along edges shared by four faces.
    """
    vertices: list[list[str]] = []
    faces: list[list[int]] = []
    block: list[int] = []
    with open(obj_path) as f:
        for line in f:
            if line.startswith("o "):
                block.append(len(faces))
            elif line.startswith("v "):
                vertices.append(line.split()[1:4])
            elif line.startswith("f "):
                idx = [int(tok.split("/")[0]) - 1 for tok in line.split()[1:]]
                faces.extend([idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1))
    mesh = trimesh.Trimesh(
        np.asarray(vertices, dtype=float).reshape(-1, 3),
        np.asarray(faces, dtype=np.int64).reshape(-1, 3),
        process=False,
    )
    part = np.searchsorted(np.asarray(block or [0]), np.arange(len(faces)), side="right") - 1
    return mesh, np.maximum(part, 0)


def _has_floating_piece(mesh: trimesh.Trimesh, part: np.ndarray, gap: float = 0.0005) -> bool:
    """True when the parts (face labels `part` (F,)) fall into more than one group whose bounding
    boxes come within `gap` of each other: a rigid body with a piece floating apart from the rest.
    Bounding-box proximity is necessary for touching, so this never splits a connected object."""
    from scipy.sparse.csgraph import connected_components

    labels = np.unique(part)
    if len(labels) < 2:
        return False
    corners = [mesh.triangles[part == k].reshape(-1, 3) for k in labels]
    b = np.array([(c.min(axis=0), c.max(axis=0)) for c in corners])
    near = np.all(
        (b[:, None, 0] <= b[None, :, 1] + gap) & (b[None, :, 0] <= b[:, None, 1] + gap), axis=2
    )
    return connected_components(near, directed=False)[0] > 1


@functools.lru_cache(maxsize=2048)
def _checked_random_urdf(path: str) -> tuple[trimesh.Trimesh | None, float, str]:
    """(mesh at the URDF's scale, plausibility rescale factor, rejection reason or "")."""
    obj_path, urdf_scale = _urdf_mesh_file_and_scale(_resolve(path))
    mesh, part = _load_obj(obj_path)
    if len(mesh.faces) == 0 or not mesh.is_watertight or not mesh.is_winding_consistent:
        return None, 1.0, "not a closed oriented surface"
    mesh.apply_transform(np.diag([*urdf_scale, 1.0]))
    if not mesh.volume > 0.0:
        return None, 1.0, "no positive volume"
    if _has_floating_piece(mesh, part):
        return None, 1.0, "disconnected pieces"
    ext = mesh.extents
    lo, hi = RANDOM_MAX_EXTENT_RANGE
    scale = float(np.clip(ext.max(), lo, hi) / ext.max())
    if ext.min() * scale > RANDOM_MIN_EXTENT_MAX:
        scale = RANDOM_MIN_EXTENT_MAX / ext.min()
    if ext.min() * scale < RANDOM_MIN_EXTENT_FLOOR:
        return None, scale, "degenerate (thinner than 5 mm)"
    scaled = mesh.copy()
    scaled.apply_scale(scale)
    if not graspable_width_ok(scaled, n_points=500):
        return None, scale, "no antipodal pair under 7.5 cm"
    return mesh, scale, ""


def random_urdf_rejection(path: str) -> str:
    """Why the random_urdfs object at `path` is left out of the dataset ("" when it is kept)."""
    return _checked_random_urdf(path)[2]


def random_urdf_scale(path: str) -> float:
    """The uniform factor applied on top of the URDF's own mesh scale to make the object
    grasp-plausible: largest extent into [5, 20] cm, then smallest extent at most 7.5 cm."""
    return _checked_random_urdf(path)[1]


def load_random_urdf_mesh(path: str, scale: float | None = None) -> trimesh.Trimesh:
    """The mesh of a random_urdfs object in metres, centred on its bounding box.

    path: the .urdf, absolute or relative to pybullet_data (e.g. "random_urdfs/012/012.urdf").
    scale: factor on top of the URDF's mesh scale; None picks `random_urdf_scale(path)`.
    Each convex part of the .obj stays its own watertight solid (the parts touch or overlap).
    Raises ValueError for objects `random_urdf_rejection` leaves out.
    """
    mesh, auto_scale, reason = _checked_random_urdf(path)
    if mesh is None:
        raise ValueError(f"{path} is not usable: {reason}")
    mesh = mesh.copy()
    mesh.apply_scale(auto_scale if scale is None else scale)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def random_urdf_objects(n: int = 250, seed: int = 0, skip: int = 0) -> list[str]:
    """`n` usable random_urdfs objects (URDF paths relative to pybullet_data), sorted.

    The candidates are visited in a seeded permutation and the first `n` that pass
    `random_urdf_rejection` after the first `skip` that pass are kept, so the subset depends only
    on `n`, `seed`, `skip` and the installed pybullet_data; `skip = m` gives objects disjoint from
    those of `skip = 0, n = m`.
    """
    if n < 0 or skip < 0:
        raise ValueError(f"n and skip must be non-negative, got {n}, {skip}")
    root = os.path.join(_pybullet_data_root(), "random_urdfs")
    names = sorted(
        d for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, f"{d}.urdf"))
    )
    chosen = []
    for i in np.random.default_rng(seed).permutation(len(names)):
        if len(chosen) == skip + n:
            break
        path = f"random_urdfs/{names[i]}/{names[i]}.urdf"
        if not random_urdf_rejection(path):
            chosen.append(path)
    if len(chosen) < skip + n:
        raise ValueError(f"only {len(chosen)} usable random_urdfs objects, {skip} + {n} requested")
    return sorted(chosen[skip:])
