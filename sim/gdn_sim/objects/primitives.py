"""Geometry helpers: watertight parts (revolved profiles, tubes, boxes) that carry the recipe of
their convex decomposition (`gdn_sim.objects.convex`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import trimesh

from gdn_sim.objects.convex import revolved_pieces, tube_pieces

SECTIONS = 64


def outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Flip a closed part whose faces point inwards (a reversed profile or a mirror)."""
    if mesh.volume < 0:
        mesh.invert()
    return mesh


@dataclasses.dataclass
class Part:
    """One watertight solid of an object, and the recipe of its convex decomposition.

    mesh: the solid where it sits in the object.
    pieces: tolerance (m, construction frame) -> point sets (k, 3), in the frame the solid was
    built in, whose convex hulls make up the solid; run only when the pieces are asked for.
    transform: (4, 4) from the construction frame to where `mesh` is now; every move of the
    mesh goes through `_transformed`, which moves both.
    """

    mesh: trimesh.Trimesh
    pieces: Callable[[float], list[np.ndarray]]
    transform: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))

    def convex_points(self, tolerance: float) -> list[np.ndarray]:
        """Point sets (k, 3) in the object frame, whose hulls match the solid within
        `tolerance` (m) there: a stretching transform gets a finer split."""
        stretch = float(np.linalg.norm(self.transform[:3, :3], 2))
        return [
            trimesh.transform_points(points, self.transform)
            for points in self.pieces(tolerance / stretch)
        ]


def convex_part(mesh: trimesh.Trimesh) -> Part:
    """A part that is convex already: its own single piece."""
    points = np.array(mesh.vertices)
    return Part(mesh, lambda tolerance: [points])


def _transformed(part: Part, matrix: np.ndarray) -> Part:
    part.mesh.apply_transform(matrix)
    part.transform = matrix @ part.transform
    return part


def assemble(parts: Sequence[Part]) -> tuple[trimesh.Trimesh, list[Part]]:
    """Concatenate watertight parts and move the origin to the bounding-box centre, parts too."""
    for part in parts:
        if not part.mesh.is_watertight or not part.mesh.is_winding_consistent:
            raise RuntimeError("generator produced a part that is not a closed oriented surface")
    mesh = trimesh.util.concatenate([outward(p.mesh) for p in parts])
    shift = np.eye(4)
    shift[:3, 3] = -mesh.bounds.mean(axis=0)
    mesh.apply_transform(shift)
    return mesh, [_transformed(part, shift) for part in parts]


def revolve(profile: np.ndarray, sections: int = SECTIONS) -> Part:
    """Solid of revolution about +z of an (r, z) polyline (n, 2) that starts and ends on the axis
    (or is a closed loop off the axis)."""
    profile = np.asarray(profile, dtype=float)
    # Points a few microns apart (an offset curve crossing its floor next to a sample) give
    # sliver triangles that break the closed surface: keep the ends, drop the second of a pair.
    keep = np.r_[True, np.linalg.norm(np.diff(profile, axis=0), axis=1) > 1e-5]
    if not keep[-1]:
        keep[np.nonzero(keep)[0][-1]] = False
        keep[-1] = True
    kept = profile[keep]
    mesh = outward(trimesh.creation.revolve(kept, sections=sections))
    return Part(mesh, lambda tolerance: revolved_pieces(kept, sections, tolerance))


def torus(major: float, minor: float, major_sections: int, minor_sections: int) -> Part:
    """trimesh's torus about +z: the revolved circle of `minor_sections` points."""
    mesh = trimesh.creation.torus(major, minor, major_sections, minor_sections)
    phi = np.linspace(0.0, 2 * np.pi, minor_sections + 1)
    loop = np.stack([major + minor * np.cos(phi), minor * np.sin(phi)], axis=1)
    return Part(mesh, lambda tolerance: revolved_pieces(loop, major_sections, tolerance))


def arc(centre: Sequence[float], radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """(n, 2) points on a circle from angle a0 to a1 (radians)."""
    a = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1)


def superellipse_quarter(
    start: Sequence[float], end: Sequence[float], exponent: float, n: int, horizontal_first: bool
) -> np.ndarray:
    """(n, 2) quarter superellipse from `start` to `end`: leaves `start` horizontally and arrives
    at `end` vertically when `horizontal_first`, else the other way round. exponent 2 is an
    ellipse, 1 a straight line, larger values square it off."""
    phi = np.linspace(0.0, np.pi / 2, n)
    s = np.sin(phi) ** (2.0 / exponent)
    c = 1.0 - np.cos(phi) ** (2.0 / exponent)
    (r0, z0), (r1, z1) = start, end
    if horizontal_first:
        return np.stack([r0 + (r1 - r0) * s, z0 + (z1 - z0) * c], axis=1)
    return np.stack([r0 + (r1 - r0) * c, z0 + (z1 - z0) * s], axis=1)


def shell_profile(outer: np.ndarray, wall: float, bottom: float) -> np.ndarray:
    """Closed (r, z) profile of a thin-walled container open at the top.

    outer: (n, 2) outer surface from the axis at the base (r = 0) up to the rim, rising.
    The inner surface is `outer` offset inwards by `wall`, its floor `bottom` above the base, and a
    half-round rim joins the two, so revolving the result gives a watertight open shell.
    """
    outer = np.asarray(outer, dtype=float)
    if outer.ndim != 2 or outer.shape[1] != 2 or outer[0, 0] != 0.0:
        raise ValueError(f"outer must be (n, 2) starting on the axis, got {outer.shape}")
    tangent = np.gradient(outer, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal_in = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    inner = outer + wall * normal_in
    floor = outer[0, 1] + bottom
    below = np.nonzero(inner[:, 1] <= floor)[0]
    if len(below):
        k = below[-1] + 1
        a, b = inner[k - 1], inner[k]
        crossing = a + (b - a) * (floor - a[1]) / (b[1] - a[1])
        rest = np.vstack([crossing, inner[k:]])
    else:
        floor, rest = inner[0, 1], inner[1:]
    # points the offset pushed onto (or across) the axis would make degenerate triangles
    inner = np.vstack([[0.0, floor], rest[rest[:, 0] > 1e-6]])
    centre = 0.5 * (outer[-1] + inner[-1])
    across = inner[-1] - outer[-1]
    radius = 0.5 * np.linalg.norm(across)
    across /= 2 * radius
    theta = np.linspace(0.0, np.pi, 9)[1:-1, None]
    rim = centre - radius * np.cos(theta) * across + radius * np.sin(theta) * tangent[-1]
    return np.vstack([outer, rim, inner[::-1]])


def tube(
    path: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    exponent: float | np.ndarray = 2.0,
    sides: int = 24,
) -> Part:
    """Closed tube through `path` (n, 3) with superellipse sections of half-sizes `a` (n,) along
    `u` (n, 3) and `b` (n,) along `v` (n, 3), capped flat at both ends. exponent (scalar or (n,)):
    2 is an ellipse, larger values a rounded rectangle."""
    path = np.asarray(path, dtype=float)
    n = len(path)
    if path.shape != (n, 3) or np.shape(u) != (n, 3) or np.shape(v) != (n, 3):
        raise ValueError(f"path, u, v must be (n, 3), got {path.shape}, {np.shape(u)}")
    phi = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    e = np.broadcast_to(np.asarray(exponent, dtype=float), (n,))[:, None]
    cs = np.sign(np.cos(phi)) * np.abs(np.cos(phi)) ** (2.0 / e)
    sn = np.sign(np.sin(phi)) * np.abs(np.sin(phi)) ** (2.0 / e)
    rings = (
        path[:, None, :]
        + (np.asarray(a)[:, None] * cs)[..., None] * np.asarray(u)[:, None, :]
        + (np.asarray(b)[:, None] * sn)[..., None] * np.asarray(v)[:, None, :]
    )
    vertices = np.vstack([rings.reshape(-1, 3), path[0], path[-1]])
    i = np.arange(n - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    j1 = (j + 1) % sides
    quads_a = np.stack([i + j, i + j1, i + sides + j1], axis=-1).reshape(-1, 3)
    quads_b = np.stack([i + j, i + sides + j1, i + sides + j], axis=-1).reshape(-1, 3)
    start, end = n * sides, n * sides + 1
    cap0 = np.stack([np.full(sides, start), j1[0], j[0]], axis=-1)
    cap1 = np.stack([np.full(sides, end), (n - 1) * sides + j[0], (n - 1) * sides + j1[0]], axis=-1)
    faces = np.vstack([quads_a, quads_b, cap0, cap1])
    mesh = outward(trimesh.Trimesh(vertices, faces, process=True))
    return Part(mesh, lambda tolerance: tube_pieces(rings, tolerance))


def rounded_box(
    extents: Sequence[float], corner_radius: float, edge_radius: float, n_corner: int = 8
) -> Part:
    """Convex box with plan corners of `corner_radius` (vertical edges) and top/bottom edges of
    `edge_radius`: the convex hull of rounded-rectangle outlines stacked along z."""
    hx, hy, hz = 0.5 * np.asarray(extents, dtype=float)
    rc = min(corner_radius, hx, hy)
    re = min(edge_radius, rc, hz)
    alpha = np.linspace(0.0, np.pi / 2, n_corner)
    psi = np.linspace(-np.pi / 2, np.pi / 2, 2 * n_corner + 1)
    points = []
    # corners counter-clockwise from +x+y, each sweeping its own quarter turn
    for quadrant, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        cx, cy = sx * (hx - rc), sy * (hy - rc)
        ang = alpha + quadrant * np.pi / 2
        rho = (rc - re) + re * np.cos(psi)
        z = np.sign(psi) * (hz - re) + re * np.sin(psi)
        x = cx + rho[:, None] * np.cos(ang)[None, :]
        y = cy + rho[:, None] * np.sin(ang)[None, :]
        points.append(
            np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], axis=-1).reshape(-1, 3)
        )
    return convex_part(trimesh.convex.convex_hull(np.vstack(points)))


def scaled(part: Part, sx: float, sy: float, sz: float) -> Part:
    _transformed(part, np.diag([sx, sy, sz, 1.0]))
    outward(part.mesh)
    return part


def translated(part: Part, offset: Sequence[float]) -> Part:
    matrix = np.eye(4)
    matrix[:3, 3] = offset
    return _transformed(part, matrix)


def rotated(part: Part, angle: float, axis: Sequence[float]) -> Part:
    return _transformed(part, trimesh.transformations.rotation_matrix(angle, axis))
