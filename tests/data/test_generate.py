"""The --small dataset, generated once per test session, checked for real properties."""

from __future__ import annotations

import hashlib
import json
import os
from collections import Counter

import numpy as np
import pytest
import trimesh

from gdn_core import frames, gripper
from gdn_data import generate, loader
from gdn_data.config import PRESETS
from gdn_sim import objects, physics

pytestmark = pytest.mark.slow  # generates datasets and runs the physics test on them


@pytest.fixture(scope="session")
def records(small_dataset):
    return loader.load_records(small_dataset)


def _spec(root, object_id) -> objects.ObjectSpec:
    manifest = json.loads((root / "manifest.json").read_text())
    return objects.ObjectSpec.from_dict(
        next(o for o in manifest["objects"] if o["object_id"] == object_id)
    )


def _mesh(root, object_id) -> trimesh.Trimesh:
    return objects.load_mesh(_spec(root, object_id))


def test_every_object_of_the_catalogue_is_written_with_a_split(small_dataset, records):
    manifest = json.loads((small_dataset / "manifest.json").read_text())
    assert len(records) == len(manifest["objects"]) == 11 * 2
    assert {r.category for r in records} == set(objects.CATEGORIES) | {objects.RANDOM_CATEGORY}
    for cat in {r.category for r in records}:
        splits = {r.split for r in records if r.category == cat}
        assert splits == {"train", "test"}, cat
    # successes exist in most objects: the sampler and the physics test are not at odds
    assert sum(r.labels.any() for r in records) >= 0.8 * len(records)


def test_labels_agree_with_a_rerun_of_the_physics_test(small_dataset, records):
    rng = np.random.default_rng(0)
    agree, total = 0, 0
    for rec in records[::3]:
        idx = rng.choice(len(rec.grasps), size=min(30, len(rec.grasps)), replace=False)
        with physics.GraspPhysics(PRESETS["small"].protocol) as sim:
            spec = _spec(small_dataset, rec.object_id)
            sim.load_object(objects.load_mesh(spec), parts=objects.load_convex_parts(spec))
            relabel = sim.evaluate(rec.grasps[idx], seed=12345)
        agree += int(np.sum(relabel == rec.labels[idx]))
        total += len(idx)
    assert agree / total >= 0.95, f"agreement {agree}/{total}"


def test_successful_grasps_close_on_the_object_surface(small_dataset, records):
    inside = []
    for rec in records:
        if not rec.labels.any():
            continue
        mesh = _mesh(small_dataset, rec.object_id)
        surface = mesh.sample(4000, return_index=False)
        for T in rec.successes[:20]:
            pts_hand = frames.transform_points(frames.invert_rigid(T), surface)
            inside.append(gripper.closing_region_contains(pts_hand).any())
    assert np.mean(inside) >= 0.99


def test_views_are_partial_and_see_only_front_faces(small_dataset, records):
    for rec in records[::2]:
        mesh = _mesh(small_dataset, rec.object_id)
        for v in range(len(rec.view_points)):
            T_world_camera = rec.view_T_world_camera[v]
            pts_world = frames.transform_points(T_world_camera, rec.view_points[v].astype(float))
            _, dist, face = trimesh.proximity.closest_point(mesh, pts_world)
            assert np.median(dist) < 1e-3
            rays = pts_world - T_world_camera[:3, 3]
            facing = np.sum(mesh.face_normals[face] * rays, axis=1)
            # a visible point sits on a face that looks back at the camera
            assert np.mean(facing < 0) > 0.97, rec.object_id


@pytest.mark.parametrize("roll", [False, True])
def test_loader_batches_are_in_the_model_frame(records, roll):
    sampler = loader.GraspBatchSampler(
        records, objects_per_batch=4, grasps_per_object=8, roll_about_optical_axis=roll
    )
    batch = sampler.sample(np.random.default_rng(0))
    assert batch.points.shape == (4, PRESETS["small"].num_points, 3)
    np.testing.assert_allclose(batch.points.mean(axis=1), 0.0, atol=1e-5)
    by_id = {r.object_id: r for r in records}
    for b, object_id in enumerate(batch.object_ids):
        rec = by_id[object_id]
        v = batch.view_indices[b]
        # back to the object frame: T_obj_hand = T_obj_camera · T_camera_model · T_model_hand
        T_obj_model = rec.view_T_world_camera[v] @ batch.T_camera_model[b]
        T_obj_hand = T_obj_model @ batch.T_model_hand[b]
        for T in T_obj_hand:
            err = np.abs(rec.successes - T).reshape(len(rec.successes), -1).max(axis=1)
            assert err.min() < 1e-6
        # the points are the camera-frame cloud, whether or not the view was rolled
        np.testing.assert_allclose(
            frames.transform_points(batch.T_camera_model[b], batch.points[b].astype(float)),
            rec.view_points[v],
            atol=1e-5,
        )


def test_rolled_views_turn_about_the_optical_axis_only(records):
    sampler = loader.GraspBatchSampler(
        records, objects_per_batch=8, grasps_per_object=4, roll_about_optical_axis=True
    )
    batch = sampler.sample(np.random.default_rng(3))
    by_id = {r.object_id: r for r in records}
    angles = []
    for k, object_id in enumerate(batch.object_ids):
        points, _, T_camera_model = loader.view_in_model_frame(
            by_id[object_id], batch.view_indices[k]
        )
        R_rolled_model = batch.T_camera_model[k][:3, :3].T @ T_camera_model[:3, :3]
        np.testing.assert_allclose(R_rolled_model[2], [0.0, 0.0, 1.0], atol=1e-9)
        angles.append(np.arctan2(R_rolled_model[1, 0], R_rolled_model[0, 0]))
        # depth along the optical axis is kept; the rest turns about it
        np.testing.assert_allclose(batch.points[k, :, 2], points[:, 2], atol=1e-6)
        np.testing.assert_allclose(batch.points[k], points @ R_rolled_model.T, atol=1e-5)
    assert np.ptp(angles) > 1.0  # an angle per view, not one for the batch


def test_the_datasets_cameras_are_upright(records):
    # so a view's model frame has its camera's orientation (gdn_core.frames.MODEL_FRAME)
    for rec in records:
        for T_world_camera in rec.view_T_world_camera:
            np.testing.assert_allclose(
                frames.upright_camera_rotation(T_world_camera), np.eye(3), atol=1e-12
            )


def _is_farthest_point_sample(points: np.ndarray, order: np.ndarray, tol: float) -> bool:
    """Naive check: every pick is, within tol metres, the farthest point from the picks before."""
    d = np.linalg.norm(points - points[order[0]], axis=1)
    for j in order[1:]:
        if d[j] < d.max() - tol:
            return False
        d = np.minimum(d, np.linalg.norm(points - points[j], axis=1))
    return True


def test_a_views_pointnet_groups_hold_for_its_rolled_copies(records):
    # The training loop caches each view's neighbourhoods and uses them for its rolled copies:
    # a roll keeps every distance, up to rounding (which can flip a near-tie of the farthest
    # point sampling: then the rolled cloud's own sampling differs, and both are valid).
    from gdn_core.pointnet_groups import pointnet_groups
    from gdn_train.config import ModelConfig

    levels = ModelConfig().grouping_levels()
    rng = np.random.default_rng(0)
    for rec in records:
        points, _, _ = loader.view_in_model_frame(rec, 0)
        groups = pointnet_groups(points.astype(np.float32), levels)
        T = frames.roll_about_optical_axis(rng.uniform(0.0, 2.0 * np.pi))
        current = (points @ T[:3, :3].T).astype(np.float32).astype(np.float64)
        for level, (centroid_idx, neighbour_idx) in zip(levels, groups, strict=True):
            assert _is_farthest_point_sample(current, centroid_idx, tol=1e-6), rec.object_id
            centroids = current[centroid_idx]
            inside = np.linalg.norm(current[None] - centroids[:, None], axis=-1) <= level.radius
            gap = np.linalg.norm(current[neighbour_idx] - centroids[:, None], axis=-1)
            has_any = inside.any(axis=1)
            assert np.all(gap[has_any] <= level.radius + 1e-6), rec.object_id
            current = centroids


def test_generation_resumes_and_is_deterministic(small_dataset, tmp_path):
    # copy the dataset, delete one shard, resume: only that shard is rebuilt, and identically.
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(small_dataset, root)
    victim = loader.shard_paths(root)[3]
    (root / "objects" / ".half_written.tmp.npz").write_bytes(b"interrupted")
    before = {p.name: p.stat().st_mtime_ns for p in loader.shard_paths(root)}
    with np.load(victim) as z:
        labels_before, grasps_before = z["labels"].copy(), z["grasps"].copy()
    os.remove(victim)
    generate.generate_dataset(PRESETS["small"], root, workers=1)
    after = {p.name: p.stat().st_mtime_ns for p in loader.shard_paths(root)}
    assert not (root / "objects" / ".half_written.tmp.npz").exists()
    assert set(after) == set(before)
    assert [n for n in after if after[n] != before[n]] == [victim.name]
    with np.load(victim) as z:
        np.testing.assert_array_equal(z["grasps"], grasps_before)
        np.testing.assert_array_equal(z["labels"], labels_before)


def test_max_objects_generates_a_prefix_of_the_order_and_a_later_run_goes_on(
    small_dataset, tmp_path
):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(small_dataset, root)
    order = generate.generation_order(json.loads((root / "manifest.json").read_text()))
    first, last_two = order[0], order[-2:]
    for object_id in (first, *last_two):
        os.remove(root / "objects" / f"{object_id}.npz")
    generate.generate_dataset(PRESETS["small"], root, 1, max_objects=len(order) - 1)
    present = {p.stem for p in loader.shard_paths(root)}
    assert present == set(order[:-1])  # the first and the second-to-last rebuilt, not the last
    generate.generate_dataset(PRESETS["small"], root, 1)
    assert {p.stem for p in loader.shard_paths(root)} == set(order)
    with pytest.raises(ValueError, match="max_objects"):
        generate.generate_dataset(PRESETS["small"], root, 1, max_objects=0)


@pytest.mark.parametrize("preset", ["default", "extra"])
def test_every_prefix_of_the_generation_order_holds_each_category_in_proportion(preset):
    config = PRESETS[preset]
    manifest = generate.manifest_for(config, config.catalogue())
    order = generate.generation_order(manifest)
    entries = {o["object_id"]: o for o in manifest["objects"]}
    assert sorted(order) == sorted(entries)
    splits = [entries[i]["split"] for i in order]
    assert splits == sorted(splits, key=lambda s: s != "test")  # the test split first
    for split in ("test", "train"):
        ids = [i for i in order if entries[i]["split"] == split]
        total = Counter(entries[i]["category"] for i in ids)
        # every prefix within 3 objects of each category's share (the catalogue's own order,
        # category after category, is off by up to 60 in the extra preset's test split)
        got: Counter[str] = Counter()
        for k, i in enumerate(ids, start=1):
            got[entries[i]["category"]] += 1
            for category, n in total.items():
                assert abs(got[category] - k * n / len(ids)) <= 3.0, (split, k, category)


def test_relabel_agreement_samples_at_least_the_asked_grasps(small_dataset):
    from gdn_data.stats import relabel_agreement

    result = relabel_agreement(small_dataset, num_grasps=45, seed=3)
    assert result["objects"] == 4 and result["grasps"] >= 45  # ceil(45 / 4) = 12 each
    assert result["agreement"] >= 0.9


@pytest.mark.parametrize(
    "a, b", [("default", "val"), ("default", "extra"), ("val", "extra"), ("table", "table-val")]
)
def test_the_presets_share_no_object(a, b):
    """The validation and extra presets' objects follow the default's (table-val's the table
    preset's): no shared id, seed or mesh, the same generator and labels (only the catalogue's
    size and start differ, how many candidates an object gets and, on a table, how many near
    it)."""
    first, second = PRESETS[a], PRESETS[b]
    d, v = first.catalogue(), second.catalogue()
    assert len(v) == second.per_category * len(objects.CATEGORIES) + second.n_random
    assert {s.object_id for s in d}.isdisjoint(s.object_id for s in v)
    assert {s.seed for s in d if s.seed is not None}.isdisjoint(s.seed for s in v)
    assert {s.source for s in d if s.source}.isdisjoint(s.source for s in v if s.source)
    differ = {k for k in second.to_dict() if second.to_dict()[k] != first.to_dict().get(k)}
    assert differ <= {
        "name",
        "per_category",
        "n_random",
        "first_index",
        "first_random",
        "candidates",
        "table",
    }
    # the same antipodal sampler and physics test: only the number of candidates may differ
    ca, cb = first.candidates.to_dict(), second.candidates.to_dict()
    assert {k for k in ca if ca[k] != cb[k]} <= {"num_candidates"}
    assert first.protocol == second.protocol


def test_datasets_that_start_at_zero_record_no_offsets():
    default = PRESETS["default"]
    # datasets that start at 0 record no offsets: the default manifest (and hash) is unchanged
    assert "first_index" not in default.to_dict() and "first_random" not in default.to_dict()


# sha256 of each preset's manifest as written (json.dumps(manifest, indent=1)) before the novel
# families and presets were added: adding categories must not change an existing dataset
PRESET_MANIFEST_SHA256 = {
    "default": "ad943687bcb6a6668ad212f1288f79eda4d9626e9d2857a845839d92ebecc299",
    "small": "58b395209ca978a9c2a7edd0f41e92144298dd5f029fa57d08adae8f58bf3663",
    "val": "31002615e35b48b88c69f2d0b0aeed8ddb64c0894cf978e1abcecfd8cff08513",
    "table": "643e5232a0e8928b8af4ab74ff482de939d7fceb40c08756da9c29028d6cafa1",
    "table-small": "c0e79cc7751d88d6650c852ef4fbad48a55bd72cef4d638d6a8550519533fa55",
    "extra": "26dfa8156b92273fa86bbcdc97500f7947f2ff0e0157495597eb51a328b5ad90",
}


@pytest.mark.slow  # the catalogues of the large presets (~10 s each on 2 busy cores)
@pytest.mark.parametrize("preset", sorted(PRESET_MANIFEST_SHA256))
def test_existing_presets_manifests_are_unchanged(preset):
    config = PRESETS[preset]
    manifest = json.dumps(generate.manifest_for(config, config.catalogue()), indent=1)
    assert hashlib.sha256(manifest.encode()).hexdigest() == PRESET_MANIFEST_SHA256[preset]
    assert "categories" not in config.to_dict()


def test_novel_presets_hold_the_novel_families_with_a_held_out_split():
    config = PRESETS["novel-table"]
    manifest = generate.manifest_for(config, config.catalogue())
    entries = manifest["objects"]
    assert Counter(o["category"] for o in entries) == {c: 12 for c in objects.NOVEL_CATEGORIES}
    assert Counter(o["split"] for o in entries) == {"test": 24, "train": 48}  # 4 of 12 each
    assert list(manifest["config"]["categories"]) == list(objects.NOVEL_CATEGORIES)
    assert config.table is not None and not any(o["category"] == "random" for o in entries)
    small = PRESETS["novel-table-small"]
    ids = {s.object_id for s in small.catalogue()}
    assert len(ids) == 12 and ids <= {o["object_id"] for o in entries}
    # round trip through a written manifest
    assert json.loads(json.dumps(manifest["config"]))["categories"] == list(small.categories)
