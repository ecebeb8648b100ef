"""Category generators: each takes its own RNG and returns the parts of one object (the ten
CAT10 categories; dimensions in the package docstring)."""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import trimesh

from gdn_sim.objects.convex import slab_pieces
from gdn_sim.objects.primitives import (
    SECTIONS,
    Part,
    arc,
    assemble,
    convex_part,
    outward,
    revolve,
    rotated,
    rounded_box,
    scaled,
    shell_profile,
    superellipse_quarter,
    torus,
    translated,
    tube,
)

CATEGORIES = (
    "book",
    "bottle",
    "bowl",
    "cap",
    "cellphone",
    "cup",
    "hammer",
    "mug",
    "scissors",
    "shampoo",
)

# Bounding-box extents (x, y, z) in metres that the generators stay within, per category.
EXTENT_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "book": ((0.15, 0.30), (0.093, 0.24), (0.015, 0.05)),
    "bottle": ((0.055, 0.09), (0.055, 0.09), (0.18, 0.33)),
    "bowl": ((0.11, 0.22), (0.11, 0.22), (0.04, 0.10)),
    "cap": ((0.24, 0.30), (0.15, 0.21), (0.085, 0.135)),
    "cellphone": ((0.114, 0.172), (0.06, 0.078), (0.007, 0.013)),
    "cup": ((0.06, 0.095), (0.06, 0.095), (0.06, 0.13)),
    "hammer": ((0.25, 0.36), (0.095, 0.135), (0.02, 0.06)),
    "mug": ((0.095, 0.14), (0.07, 0.095), (0.078, 0.117)),
    "scissors": ((0.12, 0.25), (0.06, 0.12), (0.005, 0.01)),
    "shampoo": ((0.055, 0.09), (0.03, 0.055), (0.14, 0.25)),
}

# How far (m) the union of an object's convex pieces may stray from its solid (see
# `generate_object_parts`): a third of the grasp sampler's 1.5 mm clearance, so a cleared grasp
# does not become a collision. Halving it about doubles the pieces of a wide bowl or a cap
# (~240 and ~390 at 0.5 mm, which slow PyBullet to ~55 ms a grasp against ~35 ms for a cup).
PIECE_TOLERANCE = 0.0005


def _book(rng: np.random.Generator) -> list[Part]:
    length = rng.uniform(0.15, 0.30)
    width = length * rng.uniform(0.62, 0.80)
    thick = rng.uniform(0.015, 0.05)
    if rng.random() < 0.5:
        r = rng.uniform(0.001, 0.003)
        return [rounded_box((length, width, thick), r, r)]
    board = rng.uniform(0.002, 0.003)
    overhang = rng.uniform(0.002, 0.004)
    spine = rng.uniform(0.002, 0.004)
    parts = [
        translated(
            rounded_box((length, width, board), 0.002, 0.001), (0, 0, s * (thick - board) / 2)
        )
        for s in (-1, 1)
    ]
    x = np.linspace(-length / 2, length / 2, 2)
    _, ey, ez = np.eye(3)
    parts.append(
        tube(
            np.stack([x, np.full(2, -width / 2 + spine), np.zeros(2)], axis=1),
            np.tile(ey, (2, 1)),
            np.tile(ez, (2, 1)),
            np.full(2, spine),
            np.full(2, thick / 2),
            sides=32,
        )
    )
    pages = (length - 2 * overhang, width - spine - overhang, thick - 2 * board + 0.0004)
    parts.append(translated(rounded_box(pages, 0.001, 0.0005), (0, (spine - overhang) / 2, 0)))
    return parts


def _cellphone(rng: np.random.Generator) -> list[Part]:
    width = rng.uniform(0.06, 0.078)
    length = width * rng.uniform(1.9, 2.2)
    thick = rng.uniform(0.007, 0.011)
    corner = rng.uniform(0.006, 0.012)
    parts = [rounded_box((length, width, thick), corner, thick / 2 * rng.uniform(0.5, 1.0))]
    if rng.random() < 0.7:
        bump_h = rng.uniform(0.0008, 0.002)
        bx, by = rng.uniform(0.02, 0.04), rng.uniform(0.02, 0.035)
        margin = rng.uniform(0.006, 0.012)
        bump = rounded_box((bx, by, bump_h + 0.001), 0.006, 0.0005)
        centre = (
            length / 2 - margin - bx / 2,
            width / 2 - margin - by / 2,
            -thick / 2 - bump_h / 2 + 0.0005,
        )
        parts.append(translated(bump, centre))
    return parts


def _bottle(rng: np.random.Generator) -> list[Part]:
    height = rng.uniform(0.18, 0.33)
    r_body = rng.uniform(0.055, 0.09) / 2
    r_neck = rng.uniform(0.022, 0.032) / 2
    foil = rng.random() < 0.3
    cap_h = rng.uniform(0.025, 0.04) if foil else rng.uniform(0.012, 0.022)
    r_cap = r_neck + (rng.uniform(0.0003, 0.0008) if foil else rng.uniform(0.001, 0.002))
    neck_len = rng.uniform(0.02, 0.09)
    shoulder_len = np.clip((r_body - r_neck) * rng.uniform(0.8, 2.5), 0.02, 0.09)
    budget = 0.6 * height - cap_h
    if neck_len + shoulder_len > budget:
        shrink = budget / (neck_len + shoulder_len)
        neck_len, shoulder_len = neck_len * shrink, shoulder_len * shrink
    z_shoulder = height - cap_h - neck_len - shoulder_len
    z_cap = height - cap_h
    fillet = rng.uniform(0.003, 0.01)
    body_z = np.linspace(fillet, z_shoulder, 24)
    body_r = np.full_like(body_z, r_body)
    if rng.random() < 0.3:
        centre = rng.uniform(0.35, 0.65) * z_shoulder
        body_r -= (
            r_body
            * rng.uniform(0.03, 0.08)
            * np.exp(-(((body_z - centre) / (0.12 * z_shoulder)) ** 2))
        )
    style = rng.integers(3)
    u = np.linspace(0.0, 1.0, 24)[1:]
    if style == 0:  # round shoulder
        e = rng.uniform(1.6, 3.0)
        g = (1.0 - u**e) ** (1.0 / e)
    elif style == 1:  # conical
        g = 1.0 - u
    else:  # S-shaped (wine bottle)
        g = 0.5 * (1.0 + np.cos(np.pi * u))
    shoulder = np.stack([r_neck + (r_body - r_neck) * g, z_shoulder + shoulder_len * u], axis=1)
    neck = np.array([[r_neck, z_cap]])
    top = 0.0015
    cap = np.vstack(
        [
            [r_cap, z_cap],
            [r_cap, height - top],
            arc((r_cap - top, height - top), top, 0, np.pi / 2, 4)[1:],
        ]
    )
    profile = np.vstack(
        [
            [[0.0, 0.0]],
            arc((r_body - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)[:-1],
            np.stack([body_r, body_z], axis=1),
            shoulder,
            neck,
            cap,
            [[0.0, height]],
        ]
    )
    return [revolve(profile)]


def _cup_outer(
    r_bottom: float, r_top: float, z_top: float, fillet: float, n: int = 12
) -> np.ndarray:
    """Outer surface (r, z) of a straight-walled cup from the axis to the rim: flat base, a
    fillet ending vertical at (r_bottom, fillet), a straight wall to (r_top, z_top)."""
    corner = arc((r_bottom - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)
    u = np.linspace(0.0, 1.0, n)[1:, None]
    wall = corner[-1] + u * (np.array([r_top, z_top]) - corner[-1])
    return np.vstack([[[0.0, 0.0]], corner, wall])


def _cup(rng: np.random.Generator) -> list[Part]:
    d_top = rng.uniform(0.06, 0.095)
    height = rng.uniform(0.06, 0.13)
    if rng.random() < 0.4:  # paper cup: thin wall, strong taper, rolled lip
        wall = rng.uniform(0.0015, 0.0025)
        lip = rng.uniform(0.0012, 0.002)
        bottom = rng.uniform(0.003, 0.006)
        taper = rng.uniform(0.62, 0.80)
    else:  # tumbler: thicker wall, heavy base
        wall = rng.uniform(0.0025, 0.005)
        lip = 0.0
        bottom = rng.uniform(0.005, 0.015)
        taper = rng.uniform(0.75, 0.97)
    r_top = d_top / 2 - lip + (wall / 2 if lip else 0.0)
    z_wall = height - lip - wall / 2
    outer = _cup_outer(r_top * taper, r_top, z_wall, rng.uniform(1.5, 3.0) * wall)
    parts = [revolve(shell_profile(outer, wall, bottom))]
    if lip:
        lip_ring = torus(r_top - wall / 2, lip, SECTIONS, 12)
        parts.append(translated(lip_ring, (0, 0, height - lip)))
    return parts


def _bowl(rng: np.random.Generator) -> list[Part]:
    radius = rng.uniform(0.11, 0.22) / 2
    height = float(np.clip(2 * radius * rng.uniform(0.3, 0.5), 0.04, 0.10))
    wall = rng.uniform(0.003, 0.006)
    foot = rng.uniform(0.004, 0.009) if rng.random() < 0.6 else 0.0
    r_base = radius * rng.uniform(0.3, 0.5)
    z_rim = height - wall / 2
    curve = superellipse_quarter(
        (r_base, foot), (radius, z_rim), rng.uniform(1.6, 2.6), 32, horizontal_first=True
    )
    outer = np.vstack([[[0.0, foot]], curve])
    parts = [revolve(shell_profile(outer, wall, wall * rng.uniform(1.0, 1.5)))]
    if foot:
        r_out = r_base * rng.uniform(0.8, 1.0)
        r_in = r_out - rng.uniform(0.003, 0.006)
        top = foot + 0.5 * wall
        loop = np.array([[r_in, 0.0], [r_out, 0.0], [r_out, top], [r_in, top], [r_in, 0.0]])
        parts.append(revolve(loop))
    return parts


def _mug(rng: np.random.Generator) -> list[Part]:
    radius = rng.uniform(0.07, 0.095) / 2
    height = rng.uniform(0.08, 0.115)
    wall = rng.uniform(0.003, 0.006)
    narrow = radius * rng.uniform(0.85, 1.0)
    r_bottom, r_top = (narrow, radius) if rng.random() < 0.5 else (radius, narrow)
    z_wall = height - wall / 2
    outer = _cup_outer(r_bottom, r_top, z_wall, rng.uniform(1.5, 2.5) * wall)
    parts = [revolve(shell_profile(outer, wall, rng.uniform(0.006, 0.01)))]

    def r_at(z: float) -> float:
        return r_bottom + (r_top - r_bottom) * z / z_wall

    z_hi = height - rng.uniform(0.012, 0.02)
    z_lo = rng.uniform(0.012, 0.025)
    half = (z_hi - z_lo) / 2
    reach = rng.uniform(0.022, 0.04)
    a = rng.uniform(0.004, 0.0065)
    # The tube's flat end caps must stay inside the curved wall: limit their half-width so the
    # wall's sag across the cap stays under 0.4 wall thicknesses.
    b = min(a * rng.uniform(1.0, 1.8), np.sqrt(0.8 * wall * min(r_bottom, r_top)))
    x0 = max(r_at(z_hi), r_at(z_lo))
    e = rng.uniform(2.0, 3.0)
    theta = np.linspace(np.pi / 2, -np.pi / 2, 41)
    curve_x = x0 + reach * np.abs(np.cos(theta)) ** (2.0 / e)
    curve_z = (z_hi + z_lo) / 2 + half * np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** (2.0 / e)
    xs = np.concatenate([[r_at(z_hi) - wall / 2], curve_x, [r_at(z_lo) - wall / 2]])
    zs = np.concatenate([[z_hi], curve_z, [z_lo]])
    path = np.stack([xs, np.zeros_like(xs), zs], axis=1)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    in_plane = np.stack([-tangent[:, 2], np.zeros(len(xs)), tangent[:, 0]], axis=1)
    across = np.tile([0.0, 1.0, 0.0], (len(xs), 1))
    parts.append(tube(path, in_plane, across, np.full(len(xs), a), np.full(len(xs), b)))
    return parts


def _interp_keys(s: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Linear interpolation of keyframe columns keys (k, m) (first column the abscissa) at s."""
    return np.stack([np.interp(s, keys[:, 0], keys[:, c]) for c in range(1, keys.shape[1])], axis=1)


def _hammer(rng: np.random.Generator) -> list[Part]:
    total = rng.uniform(0.25, 0.36)
    head_len = rng.uniform(0.095, 0.135)
    ay = rng.uniform(0.011, 0.016)
    az = ay * rng.uniform(0.65, 0.8)
    kind = rng.integers(3)
    ex, ey, ez = np.eye(3)
    if kind == 0:  # claw hammer: lofted along y from the claw tip to the striking face
        y_face = head_len * rng.uniform(0.45, 0.55)
        y_claw = head_len - y_face
        e_half = ay + rng.uniform(0.003, 0.006)
        eye_ax = rng.uniform(0.012, 0.016)
        eye_az = max(az + 0.002, rng.uniform(0.011, 0.014))
        r_face = rng.uniform(0.012, 0.016)
        face_len = min(rng.uniform(0.025, 0.035), y_face - e_half - 0.004)
        bend = rng.uniform(0.008, 0.02)
        # columns: s (along y), half-size x, half-size z, centre x, exponent
        keys = np.array(
            [
                [-y_claw, 0.002, 0.85 * eye_az, bend, 2.5],
                [-0.5 * (y_claw + e_half), 0.6 * eye_ax, 0.95 * eye_az, 0.25 * bend, 3.0],
                [-e_half, eye_ax, eye_az, 0.0, 4.0],
                [e_half, eye_ax, eye_az, 0.0, 4.0],
                [y_face - face_len, 0.8 * r_face, 0.8 * r_face, 0.0, 2.0],
                [y_face - 0.002, r_face, r_face, 0.0, 2.0],
                [y_face, r_face - 0.0015, r_face - 0.0015, 0.0, 2.0],
            ]
        )
        s = np.unique(np.concatenate([np.linspace(-y_claw, y_face, 60), keys[:, 0]]))
        ax_, az_, cx, e = _interp_keys(s, keys).T
        path = np.stack([cx, s, np.zeros_like(s)], axis=1)
        head = tube(path, np.tile(ex, (len(s), 1)), np.tile(ez, (len(s), 1)), ax_, az_, e)
    else:
        if kind == 1:  # ball-peen: round face, neck, eye, neck, ball
            r_face = rng.uniform(0.012, 0.016)
            r_eye = max(az + 0.002, rng.uniform(0.011, 0.014))
            r_ball = rng.uniform(0.011, 0.015)
            e_half = ay + rng.uniform(0.003, 0.006)
            y_face = head_len - 2 * r_ball - 0.005 - e_half
            y0 = -(e_half + 0.005 + 2 * r_ball)
            ball = arc((0.0, y0 + r_ball), r_ball, -np.pi / 2, np.pi / 3, 10)
            profile = np.vstack(
                [
                    [[0.0, y0]],
                    ball[1:],
                    [[0.8 * r_eye, -e_half - 0.002], [r_eye, -e_half], [r_eye, e_half]],
                    [[0.8 * r_face, e_half + 0.006], [r_face, y_face - 0.002]],
                    [[r_face - 0.0015, y_face], [0.0, y_face]],
                ]
            )
        else:  # mallet: chamfered cylinder
            r_m = rng.uniform(0.02, 0.03)
            c = rng.uniform(0.002, 0.004)
            h = head_len / 2
            profile = np.array(
                [[0.0, -h], [r_m - c, -h], [r_m, -h + c], [r_m, h - c], [r_m - c, h], [0.0, h]]
            )
        head = rotated(revolve(profile), -np.pi / 2, ex)
    handle_len = total + head.mesh.bounds[0, 0]  # the head reaches back to x = bounds[0, 0] < 0
    r_end = 1.2 * az
    # dense rings over the rounded butt end
    end = np.sin(np.linspace(0.0, np.pi / 2, 8))
    x = np.concatenate(
        [np.linspace(0.0, handle_len - r_end, 32), handle_len - r_end + r_end * end[1:]]
    )
    s = x / handle_len
    swell = 0.85 + 0.15 * s + rng.uniform(0.05, 0.15) * np.exp(-(((s - 0.8) / 0.12) ** 2))
    swell[32:] *= np.sqrt(np.maximum(1.0 - end[1:] ** 2, 0.02))
    path = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    n = len(x)
    handle = tube(path, np.tile(ey, (n, 1)), np.tile(ez, (n, 1)), ay * swell, az * swell)
    return [head, handle]


def _scissor_piece(
    rng: np.random.Generator,
    blade_len: float,
    blade_w: float,
    blade_t: float,
    shank: float,
    handle_t: float,
) -> list[Part]:
    """One rigid half in the z >= 0 layer: blade along +x, finger ring behind the pivot at -y,
    far enough off the axis that the other half's ring (mirrored to +y) does not touch it."""
    x = np.linspace(0.0, blade_len, 16)
    half = blade_w * (1.0 - (x / blade_len) ** rng.uniform(1.3, 2.0)) + rng.uniform(0.0, 0.0015)
    back = arc((0.0, 0.0), blade_w, np.pi / 2, 1.5 * np.pi, 9)
    outline = np.vstack([back, np.stack([x, -half], 1), np.stack([x, half], 1)[::-1]])
    pts = np.vstack(
        [
            np.column_stack([outline, np.zeros(len(outline))]),
            np.column_stack([outline, np.full(len(outline), blade_t)]),
        ]
    )
    blade = convex_part(trimesh.convex.convex_hull(pts))
    hole = rng.uniform(0.009, 0.014)
    band = rng.uniform(0.0025, 0.004)
    stretch = rng.uniform(1.0, 1.4)
    centre = np.array([-shank, -(hole + 2 * band + rng.uniform(0.001, 0.005))])
    ring = scaled(torus(hole + band, band, 48, 12), stretch, 1.0, handle_t / (2 * band))
    ring = translated(ring, (centre[0], centre[1], blade_t / 2))
    toward = -centre / np.linalg.norm(centre)
    near = centre + toward * np.array([stretch, 1.0]) * (hole + band)
    discs = []
    for c, r in ((np.zeros(2), 0.85 * blade_w), (near, 1.3 * band)):
        disc = trimesh.creation.cylinder(r, handle_t, sections=24)
        discs.append(disc.vertices + np.array([c[0], c[1], blade_t / 2]))
    bar = convex_part(trimesh.convex.convex_hull(np.vstack(discs)))
    return [blade, bar, ring]


def _scissors(rng: np.random.Generator) -> list[Part]:
    length = rng.uniform(0.13, 0.25)
    blade_len = length * rng.uniform(0.5, 0.6)
    blade_w = rng.uniform(0.006, 0.011)
    blade_t = rng.uniform(0.0015, 0.0025)
    handle_t = rng.uniform(0.004, 0.007)
    opening = np.deg2rad(rng.uniform(0.0, 20.0))
    parts = []
    for sign in (1, -1):
        shank = max(length - blade_len - 0.03, 0.03)
        piece = _scissor_piece(rng, blade_len, blade_w, blade_t, shank, handle_t)
        for p in piece:
            if sign < 0:  # the other half: the same construction turned over about x
                rotated(p, np.pi, (1, 0, 0))
            rotated(p, sign * opening / 2, (0, 0, 1))
        parts += piece
    screw = trimesh.creation.cylinder(rng.uniform(0.0025, 0.004), 2 * blade_t + 0.001, sections=24)
    return [*parts, convex_part(screw)]


def _cap(rng: np.random.Generator) -> list[Part]:
    half_len = rng.uniform(0.09, 0.105)
    half_wid = half_len * rng.uniform(0.82, 0.92)
    crown_h = rng.uniform(0.085, 0.115)
    wall = rng.uniform(0.002, 0.004)
    # a bowl-shaped shell of the crown's outline, turned upside down
    curve = superellipse_quarter(
        (0.0, 0.0), (half_len, crown_h - wall / 2), rng.uniform(2.0, 2.6), 40, horizontal_first=True
    )
    crown = scaled(revolve(shell_profile(curve, wall, wall)), 1.0, half_wid / half_len, -1.0)
    crown = translated(crown, (0, 0, crown_h))
    button_r = rng.uniform(0.005, 0.007)
    button = scaled(convex_part(trimesh.creation.icosphere(2, button_r)), 1.0, 1.0, 0.5)
    button = translated(button, (0, 0, crown_h - 0.001))
    brim_len = rng.uniform(0.06, 0.085)
    brim_wid = half_wid + rng.uniform(0.003, 0.008)
    thick = rng.uniform(0.003, 0.006)
    droop = rng.uniform(0.0, 0.015)
    span = np.deg2rad(rng.uniform(75.0, 90.0))
    psi = np.linspace(-span, span, 41)
    t = np.linspace(0.0, 1.0, 9)
    a_in, b_in = half_len - wall / 2, half_wid - wall / 2
    inner = np.stack([a_in * np.cos(psi), b_in * np.sin(psi)], axis=1)
    outer = np.stack([(half_len + brim_len) * np.cos(psi), brim_wid * np.sin(psi)], axis=1)
    xy = inner[None] + t[:, None, None] * (outer - inner)[None]
    z_top = (
        thick
        - droop * t[:, None] ** 2 * np.cos(psi)[None] ** 2
        - 0.3 * droop * np.sin(psi)[None] ** 2
    )
    brim = _slab(np.concatenate([xy, z_top[..., None]], axis=-1), thick)
    return [crown, button, brim]


def _slab(top: np.ndarray, thickness: float) -> Part:
    """Closed slab under a top surface grid (k, m, 3), `thickness` deep along -z."""
    k, m, _ = top.shape
    bottom = top - [0.0, 0.0, thickness]
    vertices = np.vstack([top.reshape(-1, 3), bottom.reshape(-1, 3)])
    idx = np.arange(k * m).reshape(k, m)
    faces = []

    def quads(a: np.ndarray, b: np.ndarray) -> None:
        # a, b: two rows of vertex indices, faces wound a0 b0 b1 / a0 b1 a1
        faces.append(np.stack([a[:-1], b[:-1], b[1:]], axis=1))
        faces.append(np.stack([a[:-1], b[1:], a[1:]], axis=1))

    off = k * m
    for i in range(k - 1):
        quads(idx[i], idx[i + 1])
        quads(idx[i + 1] + off, idx[i] + off)
    quads(idx[0] + off, idx[0])
    quads(idx[-1], idx[-1] + off)
    quads(idx[:, 0], idx[:, 0] + off)
    quads(idx[:, -1] + off, idx[:, -1])
    mesh = outward(trimesh.Trimesh(vertices, np.vstack(faces), process=True))
    return Part(mesh, lambda tolerance: slab_pieces(top, bottom, tolerance))


def _shampoo(rng: np.random.Generator) -> list[Part]:
    height = rng.uniform(0.14, 0.25)
    width = rng.uniform(0.055, 0.09)
    depth = float(np.clip(width * rng.uniform(0.4, 0.65), 0.03, 0.055))
    r = width / 2
    squash = depth / width
    if rng.random() < 0.7:  # flip cap on top
        cap_h = rng.uniform(0.018, 0.035)
        r_cap = min(rng.uniform(0.012, 0.02), 0.6 * r)
        z_body = height - cap_h + 0.002
        shoulder = rng.uniform(0.15, 0.3) * width
        narrow = r * rng.uniform(0.85, 1.0)
        r_low, r_high = (r, narrow) if rng.random() < 0.5 else (narrow, r)
        fillet = rng.uniform(0.004, 0.012)
        side_z = np.linspace(fillet, z_body - shoulder, 12)
        side_r = r_low + (r_high - r_low) * (side_z - fillet) / (side_z[-1] - fillet)
        top = superellipse_quarter(
            (r_high, z_body - shoulder),
            (0.8 * r_cap, z_body),
            rng.uniform(1.5, 3.0),
            16,
            horizontal_first=False,
        )
        profile = np.vstack(
            [
                [[0.0, 0.0]],
                arc((r_low - fillet, fillet), fillet, -np.pi / 2, 0.0, 8)[:-1],
                np.stack([side_r, side_z], axis=1),
                top[1:],
                [[0.0, z_body]],
            ]
        )
        body = scaled(revolve(profile), 1.0, squash, 1.0)
        edge = 0.002
        cap_profile = np.vstack(
            [
                [[0.0, z_body - 0.004], [r_cap, z_body - 0.004], [r_cap, height - edge]],
                arc((r_cap - edge, height - edge), edge, 0.0, np.pi / 2, 5)[1:],
                [[0.0, height]],
            ]
        )
        cap = scaled(revolve(cap_profile), 1.0, min(1.0, depth / (2 * r_cap)), 1.0)
        return [body, cap]
    # "tottle": stands on a wide oval flip cap, the closed end rounded
    cap_h = rng.uniform(0.02, 0.03)
    r_cap = r * rng.uniform(0.55, 0.8)
    c = 0.002
    cap_profile = np.array(
        [[0.0, 0.0], [r_cap - c, 0.0], [r_cap, c], [r_cap, cap_h + 0.003], [0.0, cap_h + 0.003]]
    )
    cap = scaled(
        revolve(cap_profile), 1.0, min(1.0, depth * rng.uniform(0.85, 0.98) / (2 * r_cap)), 1.0
    )
    shoulder = rng.uniform(0.2, 0.35) * width
    round_top = rng.uniform(0.01, 0.02)
    low = superellipse_quarter(
        (0.9 * r_cap, cap_h),
        (r, cap_h + shoulder),
        rng.uniform(1.5, 2.5),
        16,
        horizontal_first=True,
    )
    side_z = np.linspace(cap_h + shoulder, height - round_top, 12)[1:]
    profile = np.vstack(
        [
            [[0.0, cap_h]],
            low,
            np.stack([np.full_like(side_z, r), side_z], axis=1),
            arc((r - round_top, height - round_top), round_top, 0.0, np.pi / 2, 10)[1:],
            [[0.0, height]],
        ]
    )
    body = scaled(revolve(profile), 1.0, squash, 1.0)
    return [body, cap]


_GENERATORS: dict[str, Callable[[np.random.Generator], list[Part]]] = {
    "book": _book,
    "bottle": _bottle,
    "bowl": _bowl,
    "cap": _cap,
    "cellphone": _cellphone,
    "cup": _cup,
    "hammer": _hammer,
    "mug": _mug,
    "scissors": _scissors,
    "shampoo": _shampoo,
}


Generator = Callable[[np.random.Generator], list[Part]]


def generate_with(
    generators: Mapping[str, Generator], category: str, seed: int
) -> tuple[trimesh.Trimesh, list[Part]]:
    """The assembled mesh and parts of object `seed` of `category`, drawn by its generator in
    `generators` from an RNG of (category, seed) (CAT10 here, `novel_families` for its own)."""
    if category not in generators:
        raise ValueError(f"unknown category {category!r}; expected one of {tuple(generators)}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    # The category name enters the seed so that e.g. cup 3 and bowl 3 draw unrelated numbers.
    rng = np.random.default_rng([zlib.crc32(category.encode()), int(seed)])
    return assemble(generators[category](rng))


def convex_pieces(parts: Sequence[Part], tolerance: float) -> list[trimesh.Trimesh]:
    """The convex hulls of every part's pieces at `tolerance` (m), in the object frame."""
    # On a 0.1 um grid no two points are within trimesh's merge distance (10 nm), which would
    # fuse near-coincident ones (rings a rounding apart) and leave holes in the hull.
    return [
        trimesh.convex.convex_hull(np.round(points, 7))
        for part in parts
        for points in part.convex_points(tolerance)
    ]


def _generate(category: str, seed: int) -> tuple[trimesh.Trimesh, list[Part]]:
    return generate_with(_GENERATORS, category, seed)


def generate_object(category: str, seed: int) -> trimesh.Trimesh:
    """A watertight mesh of one object of `category`, in metres, identical for the same seed.

    Object frame: origin at the bounding-box centre, +z up in the natural resting pose (see the
    module docstring for the per-category layout and dimension ranges).
    """
    return _generate(category, seed)[0]


def generate_object_parts(
    category: str, seed: int, tolerance: float = PIECE_TOLERANCE
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """`generate_object`'s mesh and convex pieces whose union is the same solid.

    Each part is split along its construction: a revolved profile into horizontal bands (whole
    solids of revolution where they reach the axis, angular wedges of a wall elsewhere), a swept
    tube into runs of segments, a slab into blocks of cells; a convex part is its own piece.
    The union strays from the solid by at most about `tolerance` (m) where a piece bridges a
    concavity or a wedge's flat face spans a curve. Pieces of one part tile it without overlap;
    pieces of different parts overlap where the parts do.
    """
    mesh, parts = _generate(category, seed)
    return mesh, convex_pieces(parts, tolerance)
