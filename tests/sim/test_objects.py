"""Procedural objects, their convex pieces, random_urdfs subset, catalogue and split."""

import collections
import dataclasses
import functools
import itertools
import json
import os

import numpy as np
import pytest
import trimesh

from gdn_core import gripper
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_data.plots import plot_meshes_grid
from gdn_sim import objects
from gdn_sim.objects import (
    CATEGORIES,
    EXTENT_RANGES,
    PIECE_TOLERANCE,
    RANDOM_CATEGORY,
    ObjectSpec,
    antipodal_widths,
    build_object_catalogue,
    convex,
    generate_object,
    generate_object_parts,
    graspable_width_ok,
    load_convex_parts,
    load_mesh,
    load_random_urdf_mesh,
    primitives,
    random_urdf_objects,
    random_urdf_rejection,
    random_urdf_scale,
    split_train_test,
)
from gdn_sim.physics import GraspPhysics, Outcome

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def random_subset() -> list[str]:
    return random_urdf_objects(250, seed=0)


def _first_hit_z(mesh: trimesh.Trimesh, origin, direction) -> float:
    locations, _, _ = mesh.ray.intersects_location([origin], [direction], multiple_hits=False)
    assert len(locations) == 1
    return float(locations[0, 2])


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_object_is_closed_sized_centred_and_graspable(category: str, seed: int) -> None:
    mesh = generate_object(category, seed)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    lo, hi = np.array(EXTENT_RANGES[category]).T
    assert np.all(mesh.extents >= lo) and np.all(mesh.extents <= hi), mesh.extents
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-12)
    assert graspable_width_ok(mesh)


@pytest.mark.parametrize("category", CATEGORIES)
def test_generation_is_deterministic_and_seeds_differ(category: str) -> None:
    a, b, c = (
        generate_object(category, 5),
        generate_object(category, 5),
        generate_object(category, 6),
    )
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert not np.allclose(a.extents, c.extents, atol=1e-4)


@pytest.mark.parametrize("category", ["cup", "bowl", "mug"])
@pytest.mark.parametrize("seed", SEEDS)
def test_containers_are_open_thin_shells(category: str, seed: int) -> None:
    mesh = generate_object(category, seed)
    z0, z1 = mesh.bounds[:, 2]
    # Body axis: for a mug the handle widens x, so take the centre of the y-wide body.
    axis_x = mesh.bounds[0, 0] + mesh.extents[1] / 2 if category == "mug" else 0.0
    floor = _first_hit_z(mesh, (axis_x + 1e-3, 1.3e-3, z1 + 0.05), (0, 0, -1))
    # a ray down the axis passes the open rim and lands on the inside floor (bases and feet are
    # at most 2.5 cm thick together), not on a lid
    assert z0 + 0.002 < floor < z0 + min(0.025, 0.5 * (z1 - z0))
    assert mesh.volume < 0.4 * mesh.convex_hull.volume


@pytest.mark.parametrize("seed", SEEDS)
def test_cap_crown_is_open_underneath(seed: int) -> None:
    mesh = generate_object("cap", seed)
    z0, z1 = mesh.bounds[:, 2]
    crown_x = mesh.bounds[0, 0] + mesh.extents[1] / 2  # crown centre; the brim extends +x
    inside_top = _first_hit_z(mesh, (crown_x + 1e-3, 1.3e-3, z0 - 0.05), (0, 0, 1))
    assert inside_top > z0 + 0.7 * (z1 - z0)


@pytest.mark.parametrize("seed", SEEDS)
def test_mug_has_a_handle_with_a_hole(seed: int) -> None:
    mesh = generate_object("mug", seed)
    body_d = mesh.extents[1]
    assert mesh.extents[0] > body_d + 0.02
    # a ray along y just outside the body, at mid height, passes between body and handle
    x = mesh.bounds[0, 0] + body_d + 0.005
    locations, _, _ = mesh.ray.intersects_location([(x, -1.0, 0.0)], [(0, 1, 0)])
    assert len(locations) == 0
    # ... while one through the handle's outer part hits it
    x_handle = mesh.bounds[1, 0] - 0.003
    locations, _, _ = mesh.ray.intersects_location([(x_handle, -1.0, 0.0)], [(0, 1, 0)])
    assert len(locations) >= 2


def test_flat_objects_are_thin_along_z() -> None:
    for category, limit in (("book", 0.05), ("cellphone", 0.013), ("scissors", 0.01)):
        for seed in range(10):
            assert generate_object(category, seed).extents[2] <= limit


def _exit_widths_naive(mesh: trimesh.Trimesh, n_points: int, seed: int, cos_min: float):
    """Brute-force Möller-Trumbore over all triangles, with entry/exit depth counting."""
    points, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    tri = mesh.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    widths = []
    for p, f in zip(points, face, strict=True):
        d = -mesh.face_normals[f]
        o = p + 1e-6 * d
        h = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - tri[:, 0]
        u = inv * np.einsum("ij,ij->i", s, h)
        q = np.cross(s, e1)
        v = inv * (q @ d)
        t = inv * np.einsum("ij,ij->i", e2, q)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-7)
        idx = np.nonzero(hit)[0][np.argsort(t[hit])]
        depth = 1
        for k in idx:
            cos = mesh.face_normals[k] @ d
            depth += 1 if cos < 0 else -1
            if depth == 0:
                if cos >= cos_min:
                    widths.append(t[k] + 1e-6)
                break
    return np.sort(np.array(widths))


def test_antipodal_widths_match_brute_force_on_a_mug() -> None:
    mesh = generate_object("mug", 3)
    fast = np.sort(antipodal_widths(mesh, n_points=60, seed=4))
    naive = _exit_widths_naive(mesh, 60, 4, np.cos(np.deg2rad(20.0)))
    assert len(fast) == len(naive) > 30
    np.testing.assert_allclose(fast, naive, atol=1e-6)


def test_antipodal_widths_of_a_box_are_its_dimensions() -> None:
    box = trimesh.creation.box((0.03, 0.05, 0.2))
    widths = antipodal_widths(box, n_points=500, seed=0)
    assert len(widths) > 450
    nearest = np.min(np.abs(widths[:, None] - np.array([0.03, 0.05, 0.2])[None]), axis=1)
    assert nearest.max() < 1e-9


def test_graspable_width_ok_separates_small_and_large_shapes() -> None:
    assert graspable_width_ok(trimesh.creation.box((0.05, 0.05, 0.05)))
    assert graspable_width_ok(trimesh.creation.box((0.3, 0.3, 0.07)))
    assert not graspable_width_ok(trimesh.creation.box((0.1, 0.1, 0.1)))
    assert not graspable_width_ok(trimesh.creation.icosphere(3, 0.1))
    # two overlapping big boxes are one solid: no short pair from the inner faces
    a = trimesh.creation.box((0.2, 0.2, 0.2))
    b = trimesh.creation.box(
        (0.2, 0.2, 0.2), trimesh.transformations.translation_matrix((0.1, 0, 0))
    )
    assert not graspable_width_ok(trimesh.util.concatenate([a, b]))


def test_random_subset_is_large_deterministic_and_usable(random_subset: list[str]) -> None:
    assert len(random_subset) == 250 >= 200
    assert random_subset == sorted(set(random_subset))
    assert random_urdf_objects(250, seed=0) == random_subset
    assert random_urdf_objects(250, seed=1) != random_subset
    for path in random_subset[:5]:
        mesh = load_random_urdf_mesh(path)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        assert 0.05 - 1e-9 <= mesh.extents.max() <= 0.20 + 1e-9
        assert mesh.extents.min() <= 0.075 + 1e-9
        np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-12)


def test_random_mesh_applies_urdf_scale_then_plausibility_scale() -> None:
    import pybullet_data

    path = "random_urdfs/000/000.urdf"
    raw = trimesh.load(
        os.path.join(pybullet_data.getDataPath(), "random_urdfs/000/000.obj"),
        force="mesh",
        process=False,
    )
    mesh = load_random_urdf_mesh(path)
    # 000.urdf declares <mesh scale="0.015 0.015 0.015">
    np.testing.assert_allclose(mesh.extents, raw.extents * 0.015 * random_urdf_scale(path))
    np.testing.assert_allclose(load_random_urdf_mesh(path, 2.0).extents, raw.extents * 0.03)


def test_unusable_random_urdfs_are_rejected() -> None:
    # 168.obj is a zero-volume sliver, 295 a flat plate, 350 a thin tube with a piece floating
    # 2 cm above it; 000 is an ordinary blob
    assert random_urdf_rejection("random_urdfs/168/168.urdf") == "not a closed oriented surface"
    assert random_urdf_rejection("random_urdfs/295/295.urdf") == "degenerate (thinner than 5 mm)"
    assert random_urdf_rejection("random_urdfs/350/350.urdf") == "disconnected pieces"
    assert random_urdf_rejection("random_urdfs/000/000.urdf") == ""
    with pytest.raises(ValueError, match="not usable"):
        load_random_urdf_mesh("random_urdfs/168/168.urdf")


def test_catalogue_and_split(random_subset: list[str]) -> None:
    specs = build_object_catalogue(per_category=40, n_random=250, seed=0)
    counts = collections.Counter(s.category for s in specs)
    assert counts == {**{c: 40 for c in CATEGORIES}, RANDOM_CATEGORY: 250}
    ids = [s.object_id for s in specs]
    assert len(set(ids)) == len(ids)
    assert "bottle_007" in ids and specs[ids.index("bottle_007")].seed == 7
    assert [s.source for s in specs if s.category == RANDOM_CATEGORY] == random_subset

    split = split_train_test(specs)
    assert set(split) == set(ids) and set(split.values()) == {"train", "test"}
    for category, n in counts.items():
        n_test = sum(split[s.object_id] == "test" for s in specs if s.category == category)
        assert n_test == round(0.15 * n)  # 6 of 40, 38 of 250
    rng = np.random.default_rng(0)
    shuffled = [specs[i] for i in rng.permutation(len(specs))]
    assert split_train_test(shuffled) == split
    assert split_train_test(specs, seed=1) != split
    # Growing a category from 40 to 44 moves at most the 4 newcomers' worth of objects plus the
    # one extra test slot (a fresh permutation would move about 10 per category).
    grown = split_train_test(build_object_catalogue(per_category=44, n_random=0))
    for category in CATEGORIES:
        old = [s.object_id for s in specs if s.category == category]
        assert sum(grown[i] != split[i] for i in old) <= 5


def test_catalogue_offsets_continue_the_catalogue(random_subset: list[str]) -> None:
    """Starting at first_index / first_random is the tail of a longer catalogue: the validation
    preset's objects follow the default's and share none of them."""
    head = build_object_catalogue(per_category=40, n_random=200, seed=0)
    tail = build_object_catalogue(per_category=3, n_random=50, first_index=40, first_random=200)
    whole = build_object_catalogue(per_category=43, n_random=250, seed=0)
    assert {s.object_id for s in head} | {s.object_id for s in tail} == {s.object_id for s in whole}
    assert {s.object_id for s in head}.isdisjoint(s.object_id for s in tail)
    assert set(random_urdf_objects(200)) | set(random_urdf_objects(50, skip=200)) == set(
        random_subset
    )
    assert [s.seed for s in tail if s.category == "mug"] == [40, 41, 42]
    with pytest.raises(ValueError, match="non-negative"):
        build_object_catalogue(per_category=1, n_random=0, first_index=-1)


def test_spec_round_trips_through_a_manifest_entry(random_subset: list[str]) -> None:
    for spec in build_object_catalogue(per_category=1, n_random=1):
        entry = json.loads(json.dumps(dict(spec.to_dict(), split="train")))
        assert ObjectSpec.from_dict(entry) == spec
    with pytest.raises(ValueError, match="category"):
        ObjectSpec.from_dict({"object_id": "cup_000"})


def test_load_mesh_dispatches(random_subset: list[str]) -> None:
    proc = ObjectSpec("cup_003", "cup", seed=3)
    assert np.array_equal(load_mesh(proc).vertices, generate_object("cup", 3).vertices)
    path = random_subset[0]
    spec = ObjectSpec("random_x", RANDOM_CATEGORY, source=path, scale=random_urdf_scale(path))
    assert np.array_equal(load_mesh(spec).vertices, load_random_urdf_mesh(path).vertices)
    with pytest.raises(ValueError, match="source"):
        load_mesh(ObjectSpec("random_y", RANDOM_CATEGORY))


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="unknown category"):
        generate_object("teapot", 0)
    with pytest.raises(ValueError, match="non-negative"):
        generate_object("cup", -1)
    with pytest.raises(ValueError, match="test_fraction"):
        split_train_test([], test_fraction=1.5)
    with pytest.raises(ValueError, match="titles"):
        plot_meshes_grid([generate_object("cup", 0)], [], "unused.png")


def test_plot_meshes_grid_writes_png(tmp_path) -> None:
    meshes = [generate_object(c, 0) for c in ("cup", "scissors")]
    path = tmp_path / "grid.png"
    plot_meshes_grid(meshes, ["cup", "scissors"], str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_module_constants() -> None:
    assert CATEGORIES == (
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
    assert set(EXTENT_RANGES) == set(CATEGORIES)
    assert objects.GRASP_WIDTH_LIMIT < gripper.OPEN_WIDTH == 0.08


# ---------------------------------------------------------------------------------------------
# Convex pieces


@functools.cache
def _object_and_pieces(category: str, seed: int):
    return generate_object_parts(category, seed)


def _inside_any(pieces: list[trimesh.Trimesh], points: np.ndarray, eps: float = 1e-7):
    """(n,) bool: inside (or within eps of) at least one convex piece, by its face planes."""
    inside = np.zeros(len(points), dtype=bool)
    for piece in pieces:
        normals, origins = piece.face_normals, piece.triangles[:, 0]
        offsets = np.einsum("ij,ij->i", normals, origins)
        inside |= np.all(points @ normals.T - offsets <= eps, axis=1)
    return inside


def _stray(mesh: trimesh.Trimesh, pieces: list[trimesh.Trimesh], n: int = 1000):
    """(how far the solid's surface sticks out of the pieces' union, how far the union sticks
    out of the solid), in metres, from n surface samples of each."""
    on_mesh = trimesh.sample.sample_surface(mesh, n, seed=1)[0]
    out = ~_inside_any(pieces, on_mesh)
    union = trimesh.util.concatenate(pieces)
    missed = trimesh.proximity.closest_point(union, on_mesh[out])[1] if out.any() else [0.0]
    on_pieces = trimesh.sample.sample_surface(union, n, seed=2)[0]
    excess = trimesh.proximity.closest_point(mesh, on_pieces)[1]
    # Cut faces between pieces lie inside the solid; the mesh's parts are closed, so a point
    # is inside the solid when one of them contains it.
    far = np.nonzero(excess > 1e-5)[0]
    components = mesh.split(only_watertight=False)
    inside = np.any([c.contains(on_pieces[far]) for c in components], axis=0)
    excess[far[inside]] = 0.0
    return float(np.max(missed)), float(np.max(excess))


# seed 1 too where the pieces are not the parts themselves (bowls and caps are slow to check)
PIECE_CASES = [(c, 0) for c in CATEGORIES] + [
    (c, 1) for c in ("bottle", "cup", "hammer", "mug", "scissors")
]


@pytest.mark.slow  # convex decomposition of every category (~10 s)
@pytest.mark.parametrize(("category", "seed"), PIECE_CASES)
def test_convex_pieces_make_up_the_solid(category: str, seed: int) -> None:
    mesh, pieces = _object_and_pieces(category, seed)
    alone = generate_object(category, seed)
    assert np.array_equal(mesh.vertices, alone.vertices) and np.array_equal(mesh.faces, alone.faces)
    assert 1 <= len(pieces) <= 500
    for piece in pieces:
        assert piece.is_watertight and piece.is_convex
        assert piece.volume == pytest.approx(piece.convex_hull.volume, rel=1e-6)
    missed, excess = _stray(mesh, pieces)
    # "about the tolerance": a bridged concavity is measured at the surface's own vertices
    assert missed <= PIECE_TOLERANCE + 1e-4 and excess <= PIECE_TOLERANCE + 1e-4, (missed, excess)
    # Pieces of one part do not overlap and stray by at most the tolerance, so the volumes
    # differ by less than the tolerance times the surface area (in practice by a fraction).
    volume = sum(p.volume for p in pieces)
    assert abs(volume - mesh.volume) < 0.3 * PIECE_TOLERANCE * mesh.area


@pytest.mark.parametrize("category", ["bowl", "cap"])
def test_a_coarser_tolerance_gives_fewer_pieces_that_stray_further(category: str) -> None:
    mesh, fine = _object_and_pieces(category, 0)
    _, coarse = generate_object_parts(category, 0, tolerance=2e-3)
    assert len(coarse) < 0.5 * len(fine)
    fine_stray, coarse_stray = max(_stray(mesh, fine, 800)), max(_stray(mesh, coarse, 800))
    assert fine_stray < coarse_stray <= 2e-3 + 2e-4


def _circle_stray(radius: float, n: int) -> float:
    """Brute force: largest radial gap between a circle and the chords of n wedges whose ends
    sit at radius 2 r / (1 + cos(pi / n)), over 20001 angles across one wedge."""
    push = 2.0 / (1.0 + np.cos(np.pi / n))
    phi = np.linspace(-np.pi / n, np.pi / n, 20001)
    chord = push * radius * np.cos(np.pi / n) / np.cos(phi)
    return float(np.max(np.abs(chord - radius)))


@pytest.mark.parametrize("radius", [0.01, 0.035, 0.05, 0.11])
@pytest.mark.parametrize("tolerance", [2e-4, 5e-4, 1e-3])
def test_wedge_count_is_the_fewest_whose_chords_stay_within_tolerance(radius, tolerance):
    n = convex.wedge_count(radius, tolerance, sections=1000)
    assert _circle_stray(radius, n) <= tolerance
    assert _circle_stray(radius, n - 1) > tolerance
    assert convex.wedge_count(radius, tolerance, sections=12) == min(n, 12)
    assert convex.wedge_count(radius, 0.0, sections=64) == 64


def test_profile_bands_match_slices_cut_by_brute_force() -> None:
    rng = np.random.default_rng(0)
    outer = np.array([[0.0, 0.0], [0.05, 0.0], [0.06, 0.03], [0.065, 0.06]])
    profile = primitives.shell_profile(outer, 0.004, 0.006)
    bands, on_axis = convex.profile_bands(profile)
    loop = np.vstack([profile, profile[:1]])
    for (lo0, z0), (hi0, _), (hi1, z1), (lo1, _) in bands:
        for u in rng.uniform(0.0, 1.0, 3):
            z = z0 + u * (z1 - z0)
            # every edge the height crosses, the axis edge included
            crossings = [
                a[0] + (b[0] - a[0]) * (z - a[1]) / (b[1] - a[1])
                for a, b in itertools.pairwise(loop)
                if min(a[1], b[1]) < z < max(a[1], b[1])
            ]
            assert np.allclose(sorted(crossings), [lo0 + u * (lo1 - lo0), hi0 + u * (hi1 - hi0)])
    # the floor reaches the axis, the wall above it does not
    floor = profile[-1, 1]
    assert np.array_equal(on_axis, bands[:, 0, 1] < floor - 1e-12)


def test_revolved_pieces_at_zero_tolerance_are_the_mesh_cells() -> None:
    outer = np.array([[0.0, 0.0], [0.05, 0.0], [0.06, 0.03], [0.065, 0.06]])
    profile = primitives.shell_profile(outer, 0.004, 0.006)
    part = primitives.revolve(profile, sections=24)
    _, on_axis = convex.profile_bands(profile)
    exact = part.pieces(0.0)
    # the floor's one solid of revolution, and 24 wedges per run of the wall: only bands between
    # straight stretches of both sides merge, so several runs remain
    assert on_axis.sum() == 1 and (len(exact) - 1) % 24 == 0 and len(exact) > 1 + 3 * 24
    volumes = [trimesh.convex.convex_hull(p).volume for p in exact]
    assert sum(volumes) == pytest.approx(part.mesh.volume, rel=1e-9)
    # a straight-walled cup: its floor, and its wall as one run in the fewest wedges for 4 cm
    cup = np.array([[0, 0], [0.04, 0], [0.04, 0.1], [0.037, 0.1], [0.037, 0.005], [0, 0.005]])
    merged = convex.revolved_pieces(cup.astype(float), 64, 1e-3)
    assert len(merged) == 1 + convex.wedge_count(0.04, 5e-4, 64)
    assert len(convex.revolved_pieces(cup.astype(float), 64, 0.0)) == 1 + 64


def grasp(centre, approach, finger_axis) -> np.ndarray:
    """T_obj_hand (4, 4): grasp centre at `centre`, hand +z along `approach`, fingers along
    +-`finger_axis`."""
    z = np.asarray(approach, dtype=float) / np.linalg.norm(approach)
    y = np.asarray(finger_axis, dtype=float)
    y = (y - y.dot(z) * z) / np.linalg.norm(y - y.dot(z) * z)
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    T[:3, 3] = np.asarray(centre, dtype=float) - GRASP_CENTRE_Z * z
    return T


@pytest.mark.slow  # a PyBullet grasp trial
def test_cup_rim_grasp_succeeds_on_the_convex_pieces() -> None:
    spec = ObjectSpec("cup_000", "cup", seed=0)
    mesh, pieces = load_mesh(spec), load_convex_parts(spec)
    # where the wall is 1 cm below the rim: the first two crossings of a ray out of the axis
    z = mesh.bounds[1, 2] - 0.01
    hits = mesh.ray.intersects_location([(0.0, 1e-4, z)], [(1.0, 0.0, 0.0)])[0]
    r_in, r_out = np.sort(hits[:, 0])[:2]
    assert 0.0015 < r_out - r_in < 0.006
    # top down, one finger inside the cup and one outside, closing across the wall
    rim = grasp([(r_in + r_out) / 2, 0.0, z], [0, 0, -1], [1, 0, 0])
    with GraspPhysics() as sim:
        sim.load_object(mesh, parts=pieces)
        assert sim.evaluate_one(rim, seed=0) == Outcome.SUCCESS
        sim.load_object(mesh, parts=[mesh.convex_hull])  # the cavity filled in
        assert sim.evaluate_one(rim, seed=0) == Outcome.COLLISION


def test_load_convex_parts_follows_the_spec(random_subset: list[str]) -> None:
    spec = ObjectSpec("mug_004", "mug", seed=4)
    big = load_convex_parts(dataclasses.replace(spec, scale=2.0))
    # the same tolerance on the object twice as large: half of it before scaling
    _, small = generate_object_parts("mug", 4, PIECE_TOLERANCE / 2)
    assert len(big) == len(small) > len(load_convex_parts(spec))
    for b, s in zip(big, small, strict=True):
        np.testing.assert_allclose(b.vertices, 2.0 * s.vertices, rtol=0, atol=1e-12)
    bounds = np.array([p.bounds for p in big])
    big_mesh = load_mesh(dataclasses.replace(spec, scale=2.0))
    np.testing.assert_allclose(
        bounds[:, 0].min(axis=0), big_mesh.bounds[0], atol=2 * PIECE_TOLERANCE
    )
    np.testing.assert_allclose(
        bounds[:, 1].max(axis=0), big_mesh.bounds[1], atol=2 * PIECE_TOLERANCE
    )
    with pytest.raises(ValueError, match="seed"):
        load_convex_parts(ObjectSpec("mug_x", "mug"))
    # random_urdfs objects: their convex blocks, exactly the mesh
    for path in random_subset[:3]:
        spec = ObjectSpec("random_x", RANDOM_CATEGORY, source=path, scale=random_urdf_scale(path))
        mesh, blocks = load_mesh(spec), load_convex_parts(spec)
        assert all(b.is_convex for b in blocks)
        assert sum(b.volume for b in blocks) == pytest.approx(mesh.volume, rel=1e-9)
        assert sum(len(b.faces) for b in blocks) == len(mesh.faces)
