"""Sensor copies of a dataset (`gdn data sensor-views`, `gdn_data.sensor_views`): the same
views through a sensor preset and the service's cleaning, the loader's mix of them, the check that
a copy belongs to the data it trains with, and `gdn eval --sensor` on them."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from gdn_core import frames
from gdn_core.defaults import CLEANING_TABLE_BAND
from gdn_data.loader import GraspBatchSampler, load_records
from gdn_data.sensor_views import SensorViewsConfig, generate_sensor_views, refusal_summary

pytestmark = pytest.mark.slow  # the table --small dataset


@pytest.fixture(scope="module")
def copies(table_small_dataset, tmp_path_factory):
    """The ideal and d435 copies of the table --small dataset's test split, and d435 twice over
    of its train split."""
    root = tmp_path_factory.mktemp("sensors")
    out = {}
    for name, sensor, split, n in (
        ("ideal", "ideal", "test", 1),
        ("d435", "d435", "test", 1),
        ("train", "d435", "train", 2),
    ):
        cfg = SensorViewsConfig(data=str(table_small_dataset), sensor=sensor, copies=n)
        out[name] = generate_sensor_views(cfg, root / name, split, workers=1, progress=False)
    return out


def _shard(root, object_id):
    with np.load(root / "objects" / f"{object_id}.npz") as z:
        return {k: z[k] for k in z.files}


def _heights(shard, v):
    """Each view point's height above the table z = 0 (the view's rest's world frame)."""
    return frames.transform_points(
        shard["view_T_world_camera"][v], shard["view_points"][v].astype(float)
    )[:, 2]


def test_an_ideal_copy_is_the_rendered_views_less_the_table_band(copies, table_small_dataset):
    for path in sorted((copies["ideal"] / "objects").glob("*.npz")):
        ideal, stored = _shard(copies["ideal"], path.stem), _shard(table_small_dataset, path.stem)
        assert ideal["view_points"].shape == stored["view_points"].shape
        np.testing.assert_array_equal(ideal["view_source"], np.arange(len(stored["view_points"])))
        np.testing.assert_array_equal(ideal["rest_labels"], stored["rest_labels"])
        assert not ideal["view_refused"].any()
        for v in range(len(stored["view_points"])):
            a, b = ideal["view_points"][v], stored["view_points"][v]
            # the same surface: every point of the copy lies on (near) the rendered view's
            gap = np.linalg.norm(a[:, None] - b[None], axis=-1).min(axis=1)
            assert np.median(gap) < 0.004, (path.stem, v)
            if stored["view_rest"][v] > 0:
                assert _heights(ideal, v).min() > CLEANING_TABLE_BAND - 1e-6
        # a clean view loses at most a small part the view sees apart (a handle's end)
        assert np.all(ideal["view_removed"][:, 2] < 0.05 * ideal["view_raw_counts"])


def test_a_d435_copy_is_noisy_and_cleaned_of_the_table(copies):
    summary = refusal_summary(copies["d435"])
    assert summary["views"] > 0 and summary["removed_table"] > 0
    moved = []
    for path in sorted((copies["d435"] / "objects").glob("*.npz")):
        noisy, ideal = _shard(copies["d435"], path.stem), _shard(copies["ideal"], path.stem)
        for v in np.flatnonzero(~noisy["view_refused"]):
            if noisy["view_rest"][v] > 0:
                assert _heights(noisy, v).min() > CLEANING_TABLE_BAND - 1e-6
            a, b = noisy["view_points"][v], ideal["view_points"][v]
            moved.append(np.linalg.norm(a.mean(axis=0) - b.mean(axis=0)))
            assert not np.array_equal(a, b)
    assert np.median(moved) < 0.01  # the same object where it was, give or take the noise


def test_copies_observe_each_view_anew(copies, table_small_dataset):
    path = next((copies["train"] / "objects").glob("*.npz"))
    twice, stored = _shard(copies["train"], path.stem), _shard(table_small_dataset, path.stem)
    n = len(stored["view_points"])
    np.testing.assert_array_equal(twice["view_source"], np.repeat(np.arange(n), 2))
    assert not np.array_equal(twice["view_points"][0], twice["view_points"][1])
    np.testing.assert_array_equal(twice["view_T_world_camera"][1], stored["view_T_world_camera"][0])


def test_a_rerun_with_another_config_is_refused(copies, table_small_dataset):
    cfg = SensorViewsConfig(data=str(table_small_dataset), sensor="harsh")
    with pytest.raises(ValueError, match="another configuration"):
        generate_sensor_views(cfg, copies["d435"], "test", workers=1, progress=False)


def test_the_loader_sees_sensor_views_by_share(copies, table_small_dataset):
    records = load_records(table_small_dataset, split="train")
    noisy = load_records(copies["train"], split="train")
    assert {r.sensor for r in noisy} == {"d435"} and {r.sensor for r in records} == {None}
    rng = np.random.default_rng(0)
    for share, expected in ((1.0, {"d435"}), (0.0, {None})):
        sampler = GraspBatchSampler(records, 8, 4, sensor_records=noisy, sensor_share=share)
        batch = sampler.sample(rng)
        assert set(batch.sensors) == expected
    mixed = GraspBatchSampler(records, 8, 4, sensor_records=noisy, sensor_share=0.5)
    seen = [s for _ in range(20) for s in mixed.sample(rng).sensors]
    assert 0.3 < seen.count("d435") / len(seen) < 0.7
    # a sensor-drawn view's cloud is the copy's
    batch = GraspBatchSampler(records, 1, 4, sensor_records=noisy, sensor_share=1.0).sample(rng)
    rec = next(r for r in noisy if r.object_id == batch.object_ids[0])
    expected = frames.points_camera_to_model(
        rec.view_points[batch.view_indices[0]].astype(float),
        rec.view_T_world_camera[batch.view_indices[0]],
    )[0]
    np.testing.assert_allclose(batch.points[0], expected, atol=1e-5)
    with pytest.raises(ValueError, match="no sensor copy"):
        GraspBatchSampler(records, 8, 4, sensor_records=[], sensor_share=0.5)


def test_refused_views_are_left_out_of_training(copies, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(copies["train"], copy)
    path = next((copy / "objects").glob("*.npz"))
    shard = _shard(copy, path.stem)
    shard["view_refused"][:] = True
    shard["view_refused"][0] = False
    np.savez_compressed(path, **shard)
    record = next(r for r in load_records(copy) if r.object_id == path.stem)
    assert len(record.view_points) == 1
    np.testing.assert_array_equal(record.view_points[0], shard["view_points"][0])


def test_sensor_data_must_be_a_copy_of_the_training_data(
    copies, table_small_dataset, small_dataset
):
    from gdn_train.records import sensor_training_records

    assert len(sensor_training_records(table_small_dataset, [copies["train"]]))
    with pytest.raises(ValueError, match=r"not of train\.data"):
        sensor_training_records(small_dataset, [copies["train"]])
    with pytest.raises(ValueError, match="not a sensor copy"):
        sensor_training_records(table_small_dataset, [small_dataset])


def test_gdn_eval_sensor_puts_the_ideal_and_the_sensor_rows_side_by_side(
    copies, table_small_dataset, exported_models, tmp_path
):
    from gdn_cli.main import app

    data = tmp_path / "table"
    shutil.copytree(table_small_dataset, data)
    (data / "sensors").mkdir()
    shutil.copytree(copies["ideal"], data / "sensors" / "ideal")
    runner = CliRunner()
    args = [
        "eval", "--model", str(exported_models["gdn"]), "--data", str(data), "--scenes",
        "table", "--rows", "service", "--views", "1", "--grasps", "4", "--workers", "1",
        "--objects-per-category", "1", "--out", str(tmp_path / "eval"), "--sensor", "d435",
    ]  # fmt: skip
    missing = runner.invoke(app, args)
    assert missing.exit_code == 2 and "gdn data sensor-views" in missing.output
    shutil.copytree(copies["d435"], data / "sensors" / "d435")
    done = runner.invoke(app, [*args, "--json", str(tmp_path / "s.json")])
    assert done.exit_code == 0, done.output
    assert "top-1 (ideal)" in done.output and "top-1 (d435)" in done.output
    reports = json.loads((tmp_path / "s.json").read_text())
    assert list(reports) == ["ideal", "d435"]
    for name, report in reports.items():
        assert report["config"]["data"].endswith(f"sensors/{name}")
        assert all(m["views"] > 0 for m in report["methods"])
    assert runner.invoke(app, [*args[:-1], "ideal"]).exit_code == 2


def test_a_fine_tune_on_sensor_views_records_them_and_resumes_only_with_them(
    copies, table_small_dataset, tmp_path, tiny_config
):
    import torch

    from gdn_train.config import TrainConfig
    from gdn_train.train import CHECKPOINT, train

    cfg = tiny_config(
        table_small_dataset,
        tmp_path / "run",
        steps=2,
        checkpoint_every=2,
        log_every=1,
        objects_per_batch=4,
        sensor_data=(str(copies["train"]),),
        sensor_share=0.5,
    )
    run = train(cfg, "cpu", False)
    dataset = torch.load(run / CHECKPOINT, weights_only=False)["dataset"]
    assert [d["path"] for d in dataset["sensor"]] == [str(copies["train"])]
    other = dataclasses.replace(
        cfg, train=dataclasses.replace(cfg.train, steps=3, sensor_share=0.25)
    )
    with pytest.raises(ValueError, match="another config"):
        train(other, "cpu", False)
    with pytest.raises(ValueError, match="sensor_data"):
        TrainConfig(sensor_share=0.5)
    with pytest.raises(ValueError, match="sensor_share"):
        TrainConfig(sensor_data=("x",), sensor_share=1.5)


def test_the_evaluator_is_measured_on_a_sensor_copy_beside_the_rendered_views(
    copies, table_small_dataset, evaluator_data, tmp_path
):
    """`gdn data evaluator --sensor d435` builds the copy's data into OUT/sensors/d435; its
    objects' ids carry the preset, on the same side of the split (`load_sets`); `gdn rank-check
    --evaluator-data OUT --sensor d435` reports the evaluator on both, each held out."""
    from gdn_cli.main import app
    from gdn_train.evaluator_run import load_sets

    data, out = tmp_path / "table", tmp_path / "evaluator"
    shutil.copytree(table_small_dataset, data)
    shutil.copytree(copies["d435"], data / "sensors" / "d435")
    shutil.copytree(evaluator_data, out)
    runner = CliRunner()
    args = [
        "data", "evaluator", "--data", str(data), "--out", str(out), "--split", "test",
        "--max-objects", "2", "--workers", "1", "--guided", "8", "--diverse", "4", "--stored",
        "8", "--perturbed", "4",
    ]  # fmt: skip
    assert runner.invoke(app, [*args, "--sensor", "harsh"]).exit_code == 2  # no such copy
    done = runner.invoke(app, [*args, "--sensor", "d435"])
    assert done.exit_code == 0, done.output
    shards, split, dataset = load_sets([out, out / "sensors" / "d435"])
    ids = [s["object_id"] for s in shards]
    noisy = [i for i in ids if i.endswith(" (d435)")]
    assert len(ids) == len(set(ids)) and len(noisy) == 2
    for i in noisy:
        assert split[i] == split[i.removesuffix(" (d435)")] == "test"
        assert dataset[i] == "table-small (d435)"
    check = runner.invoke(app, ["rank-check", "--evaluator-data", str(out), "--sensor", "d435"])
    assert check.exit_code == 0, check.output
    assert "ECE of the evaluator on table-small (d435)" in check.output
    assert "ECE of the evaluator on table-small:" in check.output
