"""What a trained model records about its data, and the checks on it: `dataset_record` (path,
name, hashes, object counts), `same_catalogue` (the same objects on the same sides, whatever the
shards' bytes), `extra_training_records` (`train.extra_data`, refused when it shares an
object with the other datasets), `sensor_training_records` (`train.sensor_data`, refused
unless it is a sensor copy of `train.data`) and `with_generator_successes` (`train.onpolicy_data`:
a generator's own successes on `train.data`'s views, refused when of another dataset)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from gdn_core import frames
from gdn_core.table import labels_on_tables
from gdn_data.evaluator_data import SOURCES, load_evaluator_data
from gdn_data.loader import ObjectRecord, load_records, shard_paths, view_in_model_frame


def extra_hashes(record: dict[str, Any], kind: str = "extra") -> list[str]:
    """The dataset hashes of a `dataset_record`'s extra datasets (`train.extra_data`), with
    kind "sensor" of its sensor copies (`train.sensor_data`), with kind "onpolicy" of its
    evaluator data (`train.onpolicy_data`)."""
    return [extra["hash"] for extra in record.get(kind, [])]


def _object_identity(entry: dict[str, Any]) -> tuple:
    """What makes two manifest entries the same object, whatever their ids."""
    return (entry["category"], entry.get("seed"), entry.get("source"), entry.get("scale", 1.0))


def extra_training_records(
    data: Path, extra: list[Path], split: str | None = None
) -> list[ObjectRecord]:
    """Every finished object of the `extra` datasets (only their `split` where one is named),
    checked to share no object (by identity, and no id) with `data` or with each other: a test
    object of `data` must never train, and the training caches key objects by id."""

    def entries(root: Path) -> dict[str, dict[str, Any]]:
        manifest = json.loads((root / "manifest.json").read_text())
        present = {p.stem for p in shard_paths(root)}
        return {o["object_id"]: o for o in manifest["objects"] if o["object_id"] in present}

    seen_ids = set(entries(data))
    seen = {
        _object_identity(o) for o in json.loads((data / "manifest.json").read_text())["objects"]
    }
    records = []
    for root in extra:
        found = entries(root)
        shared = sorted(i for i, o in found.items() if i in seen_ids or _object_identity(o) in seen)
        if shared:
            raise ValueError(
                f"train.extra_data: {root} shares {len(shared)} object(s) with the other "
                f"datasets (e.g. {shared[0]}); extra data must be new objects"
            )
        seen_ids |= set(found)
        seen |= {_object_identity(o) for o in found.values()}
        records += load_records(root, split=split)
    return records


def sensor_training_records(data: Path, sensor_data: list[Path]) -> list[ObjectRecord]:
    """The training objects of sensor copies of `data` (`gdn_data.sensor_views`), each checked
    to be one: its manifest names `data` as its source and lists the same objects on the same
    sides (a test object must never train through a copy)."""
    objects = json.loads((data / "manifest.json").read_text())["objects"]
    records = []
    for root in sensor_data:
        manifest = json.loads((root / "manifest.json").read_text())
        if "sensor" not in manifest:
            raise ValueError(
                f"train.sensor_data: {root} is not a sensor copy (gdn data sensor-views)"
            )
        if Path(manifest["sensor"]["data"]).resolve() != data.resolve() or (
            manifest["objects"] != objects
        ):
            raise ValueError(
                f"train.sensor_data: {root} is a sensor copy of {manifest['sensor']['data']},"
                f" not of train.data {data}"
            )
        records += load_records(root, split="train")
    return records


def generator_successes(record: ObjectRecord, shard: dict[str, Any], sources: tuple[str, ...]):
    """(m, 4, 4) T_obj_hand of a generator's successful grasps of `sources` in one object's
    evaluator data `shard` (`gdn data evaluator`, stored in each view's model frame), brought
    back to the object frame through the record's own views (`record`: of the dataset the shard
    was built from, not a sensor copy). Refuses a shard whose clouds are not the record's views."""
    if record.sensor is not None or record.view_rest is None:
        raise ValueError(f"{record.object_id}: on-policy grasps need the rendered table scenes")
    if "dataset_view" not in shard:
        raise ValueError(
            f"{record.object_id}: evaluator data without dataset_view (built before it was "
            "recorded): rebuild it with gdn data evaluator"
        )
    wanted = np.isin(shard["source"], [SOURCES.index(s) for s in sources]) & shard["success"]
    out = []
    for i, (v, r) in enumerate(zip(shard["dataset_view"], shard["view_rest"], strict=True)):
        points = shard["points"][i]
        p_model, T_model_world, _ = view_in_model_frame(record, int(v), len(points))
        if not np.allclose(p_model, points, atol=1e-4):
            raise ValueError(
                f"{record.object_id}: the evaluator data's view {i} is not view {v} of the dataset"
            )
        T_obj_model = frames.invert_rigid(T_model_world @ record.rest_T_world_obj[r])
        chosen = wanted & (shard["view"] == i)
        out.append(T_obj_model @ shard["T_model_hand"][chosen].astype(np.float64))
    return np.concatenate(out) if out else np.zeros((0, 4, 4))


def with_extra_successes(record: ObjectRecord, T_obj_hand: np.ndarray) -> ObjectRecord:
    """The record with grasps T_obj_hand (m, 4, 4) that hold the object floating appended,
    labelled for each rest as the dataset labels its own (`gdn_core.table.labels_on_tables`)."""
    T_obj_hand = np.asarray(T_obj_hand, dtype=np.float64)
    held = np.ones(len(T_obj_hand), bool)
    rest_labels = labels_on_tables(T_obj_hand, held, record.rest_T_world_obj[1:])
    return dataclasses.replace(
        record,
        grasps=np.concatenate([record.grasps, T_obj_hand]),
        labels=np.r_[record.labels, held],
        rest_labels=np.concatenate([record.rest_labels, rest_labels], axis=1),
    )


def with_generator_successes(
    data: Path,
    records: list[ObjectRecord],
    sensor_records: list[ObjectRecord],
    onpolicy: list[Path],
    sources: tuple[str, ...],
) -> tuple[list[ObjectRecord], list[ObjectRecord], int]:
    """On-policy training data (`train.onpolicy_data`): each of `records` of `data` (and its
    sensor copies' records: the same object, the same rests) with the successes of `sources` in
    the evaluator data folders `onpolicy` appended; each folder checked to be of `data`.
    Returns (records, sensor_records, grasps added per copy)."""
    by_id = {r.object_id: r for r in records}
    added: dict[str, list[np.ndarray]] = {}
    for root in onpolicy:
        built_on = json.loads((root / "config.json").read_text())["data"]
        if Path(built_on).resolve() != data.resolve():
            raise ValueError(
                f"train.onpolicy_data: {root} holds a generator's grasps on {built_on}, "
                f"not on train.data {data}"
            )
        for shard in load_evaluator_data(root, set(by_id)):
            T = generator_successes(by_id[shard["object_id"]], shard, sources)
            added.setdefault(shard["object_id"], []).append(T)
    extra = {k: np.concatenate(v) for k, v in added.items()}

    def extend(r: ObjectRecord) -> ObjectRecord:
        if r.object_id not in extra:
            return r
        if not np.array_equal(r.rest_T_world_obj, by_id[r.object_id].rest_T_world_obj):
            raise ValueError(f"{r.object_id}: a sensor copy with other rests than train.data's")
        return with_extra_successes(r, extra[r.object_id])

    total = sum(len(T) for T in extra.values())
    return [extend(r) for r in records], [extend(r) for r in sensor_records], total


def same_catalogue(record: dict[str, Any], root: Path) -> bool:
    """Whether the dataset at `root` has the catalogue and split of the one `record` describes
    (a `dataset_record`): the same objects on the same side, whatever the shards' bytes.

    Records from before `manifest_sha256` existed name their preset: the dataset at `root` must
    then hold exactly the manifest that preset writes, and the record's object counts. A dataset
    of another configuration over the same objects on the same sides (the table preset's scenes
    of the default catalogue) has the catalogue and split of the record's preset too.
    """
    from gdn_data.config import PRESETS
    from gdn_data.generate import manifest_for

    manifest_bytes = (root / "manifest.json").read_bytes()
    if record.get("manifest_sha256") == hashlib.sha256(manifest_bytes).hexdigest():
        return True
    preset = PRESETS.get(record.get("name", ""))
    if preset is None:
        return False
    expected = manifest_for(preset, preset.catalogue())
    if "manifest_sha256" in record:  # another configuration: the same objects, the same sides?
        return json.loads(manifest_bytes)["objects"] == json.loads(json.dumps(expected["objects"]))
    counts = [o["split"] for o in expected["objects"]]
    return json.loads(manifest_bytes) == json.loads(json.dumps(expected)) and (
        record.get("num_train_objects"),
        record.get("num_test_objects"),
    ) == (counts.count("train"), counts.count("test"))


def dataset_record(root: Path) -> dict[str, Any]:
    """What a model records about its training data: path, name, hash, object counts (of the
    catalogue, and of the shards present: a run may start before generation has finished)."""
    from gdn_data.generate import dataset_hash

    manifest = json.loads((Path(root) / "manifest.json").read_text())
    splits = [o["split"] for o in manifest["objects"]]
    return {
        "path": str(root),
        "name": manifest["config"]["name"],
        "hash": dataset_hash(Path(root)),
        "manifest_sha256": hashlib.sha256((Path(root) / "manifest.json").read_bytes()).hexdigest(),
        "num_train_objects": splits.count("train"),
        "num_test_objects": splits.count("test"),
        "num_objects_present": len(shard_paths(Path(root))),
    }
