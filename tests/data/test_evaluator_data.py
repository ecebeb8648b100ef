"""`gdn_data.evaluator_data`: the evaluator's on-generator data."""

import json

import numpy as np
import pytest

from gdn_core import so3
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_data.evaluator_data import (
    SOURCES,
    EvaluatorDataConfig,
    generate_evaluator_data,
    label_balance,
    load_evaluator_data,
    perturb_poses,
)


def _centres(T):
    return T[:, :3, 3] + GRASP_CENTRE_Z * T[:, :3, 2]


def test_perturbations_move_or_turn_within_their_ranges():
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (2000, 1, 1))
    T[:, :3, :3] = so3.random_rotmat(2000, rng)
    T[:, :3, 3] = rng.normal(scale=0.1, size=(2000, 3))
    out = perturb_poses(T, rng, (0.01, 0.03), (10.0, 30.0))
    moved = np.linalg.norm(_centres(out) - _centres(T), axis=1)
    turned = np.degrees(so3.geodesic_distance(out[:, :3, :3], T[:, :3, :3]))
    is_moved, is_turned = moved > 1e-9, turned > 1e-6
    assert np.all(is_moved | is_turned)
    assert np.all((moved[is_moved] >= 0.01 - 1e-9) & (moved[is_moved] <= 0.03 + 1e-9))
    assert np.all((turned[is_turned] >= 10 - 1e-6) & (turned[is_turned] <= 30 + 1e-6))
    # a third each: moved only, turned only, both
    shares = [
        np.mean(is_moved & ~is_turned),
        np.mean(~is_moved & is_turned),
        np.mean(is_moved & is_turned),
    ]
    np.testing.assert_allclose(shares, 1 / 3, atol=0.05)
    np.testing.assert_allclose(out[:, 3], T[:, 3])
    assert np.all(so3.is_rotmat(out[:, :3, :3]))


@pytest.mark.slow
def test_shards_hold_every_source_with_consistent_labels(evaluator_data, table_small_dataset):
    shards = load_evaluator_data(evaluator_data)
    manifest = json.loads((table_small_dataset / "manifest.json").read_text())
    assert len(shards) >= len(manifest["objects"]) // 2
    for s in shards:
        n = len(s["success"])
        assert s["T_model_hand"].shape == (n, 4, 4) and s["kept"].shape == (n,)
        assert s["view"].max() < len(s["points"]) and len(s["table"]) == len(s["points"])
        # table views carry a plane whose normal is a unit vector, floating ones none
        on_table = s["view_rest"] > 0
        np.testing.assert_allclose(np.linalg.norm(s["table"][on_table, :3], axis=1), 1.0)
        assert not s["table"][~on_table].any()
    balance = label_balance(shards)
    assert balance["grasps"] == sum(len(s["success"]) for s in shards)
    by_source = {r["source"] for r in balance["rows"] if r["grasps"]}
    assert by_source == set(SOURCES)
    # the generator's grasps are better than its unguided, hotter ones
    rate = {(r["source"], r["setting"]): r["success_rate"] for r in balance["rows"]}
    assert rate[("guided", "table")] > rate[("diverse", "table")]


@pytest.mark.slow
def test_labels_agree_with_resimulation(evaluator_data, table_small_dataset):
    """Relabel the generator's grasps of every shard with the physics test and another seed."""
    from gdn_core import frames
    from gdn_core.table import TablePlane, clears_plane
    from gdn_sim import objects, physics

    manifest = json.loads((table_small_dataset / "manifest.json").read_text())
    protocol = physics.ProtocolParams(**manifest["config"]["protocol"])
    entries = {o["object_id"]: o for o in manifest["objects"]}
    agree, total = 0, 0
    for s in load_evaluator_data(evaluator_data)[:6]:
        spec = objects.ObjectSpec.from_dict(entries[s["object_id"]])
        with np.load(table_small_dataset / "objects" / f"{spec.object_id}.npz") as z:
            view_T, rest_T = z["view_T_world_camera"], z["rest_T_world_obj"]
            view_rest_all, view_points = z["view_rest"], z["view_points"]
        rows = np.flatnonzero(s["source"] == SOURCES.index("guided"))
        with physics.GraspPhysics(protocol) as sim:
            sim.load_object(objects.load_mesh(spec), parts=objects.load_convex_parts(spec))
            for v in np.unique(s["view"][rows]):
                r = int(s["view_rest"][v])
                # the stored view this row came from (dataset_view): same rest, same cloud
                sel = rows[s["view"][rows] == v]
                c = int(s["dataset_view"][v])
                assert view_rest_all[c] == r
                k = len(view_points[0]) - len(s["points"][v])
                points_model, T_camera_model = frames.points_camera_to_model(
                    view_points[c][:-k].astype(float), view_T[c]
                )
                np.testing.assert_allclose(points_model, s["points"][v], atol=1e-5)
                T_world_model = view_T[c] @ T_camera_model
                T_obj_model = frames.invert_rigid(rest_T[r]) @ T_world_model
                T = s["T_model_hand"][sel].astype(float)
                ok = sim.evaluate(T_obj_model @ T, seed=12345)
                if r > 0:
                    ok &= clears_plane(T_world_model @ T, TablePlane.horizontal(0.0), 0.0)
                agree += int((ok == s["success"][sel]).sum())
                total += len(sel)
    assert total > 20
    assert agree / total >= 0.9


@pytest.mark.slow
def test_a_rerun_resumes_and_a_new_config_is_refused(evaluator_data):
    before = {p.name: p.stat().st_mtime_ns for p in (evaluator_data / "objects").glob("*.npz")}
    cfg = EvaluatorDataConfig(**json.loads((evaluator_data / "config.json").read_text()))
    generate_evaluator_data(
        cfg, evaluator_data, "all", workers=1, max_objects=len(before), progress=False
    )
    after = {p.name: p.stat().st_mtime_ns for p in (evaluator_data / "objects").glob("*.npz")}
    assert after == before
    with pytest.raises(ValueError, match="another configuration"):
        generate_evaluator_data(
            EvaluatorDataConfig(**{**cfg.to_dict(), "guided": 9}), evaluator_data, progress=False
        )


@pytest.mark.slow
def test_stored_rows_come_back_to_the_datasets_own_grasps_and_labels(
    evaluator_data, table_small_dataset
):
    """On-policy data (`gdn_train.records`): grasps brought back from a view's model frame to
    the object frame, and labelled for every rest. The stored candidates' rows must land on the
    dataset's own successes, with the dataset's own rest labels."""
    from gdn_data.loader import load_records
    from gdn_train.records import generator_successes, with_extra_successes

    records = {r.object_id: r for r in load_records(table_small_dataset)}
    checked = 0
    for s in load_evaluator_data(evaluator_data):
        rec = records[s["object_id"]]
        T = generator_successes(rec, s, ("stored",))
        assert len(T) == int((s["success"] & (s["source"] == SOURCES.index("stored"))).sum())
        # each is one of the dataset's grasps (float32 storage: to 1e-4)
        gap = np.abs(T[:, None, :3, :] - rec.grasps[None, :, :3, :]).max(axis=(2, 3))
        match = gap.argmin(axis=1)
        assert np.all(gap.min(axis=1) < 1e-4)
        assert rec.labels[match].all()
        extended = with_extra_successes(rec, T)
        n = len(rec.grasps)
        np.testing.assert_array_equal(extended.rest_labels[:, n:], rec.rest_labels[:, match])
        assert extended.labels[n:].all() and len(extended.grasps) == n + len(T)
        checked += len(T)
    assert checked > 20


@pytest.mark.slow
def test_onpolicy_data_joins_the_training_objects_only_of_its_own_dataset(
    evaluator_data, table_small_dataset, tmp_path
):
    import shutil

    from gdn_data.loader import load_records
    from gdn_train.records import with_generator_successes

    train = load_records(table_small_dataset, split="train")
    out, sensors, added = with_generator_successes(
        table_small_dataset, train, [], [evaluator_data], ("guided",)
    )
    ids = {r.object_id for r in train}
    expected = sum(
        int((s["success"] & (s["source"] == 0)).sum())
        for s in load_evaluator_data(evaluator_data, ids)
    )
    assert added == expected > 0 and sensors == []
    assert sum(len(r.grasps) for r in out) == sum(len(r.grasps) for r in train) + added
    # a test object's grasps never join: only the training records are extended
    assert [r.object_id for r in out] == [r.object_id for r in train]
    # the evaluator data of another dataset is refused
    other = tmp_path / "other"
    shutil.copytree(evaluator_data, other)
    config = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**config, "data": str(tmp_path)}))
    with pytest.raises(ValueError, match=r"not on train\.data"):
        with_generator_successes(table_small_dataset, train, [], [other], ("guided",))
