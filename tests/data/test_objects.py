"""Procedural objects, random_urdfs subset, catalogue and split."""

import collections
import json
import os

import numpy as np
import pytest
import trimesh

from gdn_data import objects
from gdn_data.objects import (
    CATEGORIES,
    EXTENT_RANGES,
    RANDOM_CATEGORY,
    ObjectSpec,
    antipodal_widths,
    build_object_catalogue,
    generate_object,
    graspable_width_ok,
    load_mesh,
    load_random_urdf_mesh,
    random_urdf_objects,
    random_urdf_rejection,
    random_urdf_scale,
    split_train_test,
)
from gdn_data.plots import plot_meshes_grid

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
    assert objects.GRASP_WIDTH_LIMIT < objects.PANDA_MAX_WIDTH == 0.08
