"""What a trained model records about its data, and the checks on it: `dataset_record` (path,
name, hashes, object counts), `same_catalogue` (the same objects on the same sides, whatever the
shards' bytes), `extra_training_records` (`train.extra_data`, refused when it shares an
object with the other datasets) and `sensor_training_records` (`train.sensor_data`, refused
unless it is a sensor copy of `train.data`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from gdn_data.loader import ObjectRecord, load_records, shard_paths


def extra_hashes(record: dict[str, Any], kind: str = "extra") -> list[str]:
    """The dataset hashes of a `dataset_record`'s extra datasets (`train.extra_data`), or with
    kind "sensor" of its sensor copies (`train.sensor_data`)."""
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
