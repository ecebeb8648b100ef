"""What an exported model says about itself: the contract between training and the service.

`gdn export` writes this JSON into every ONNX graph's `metadata_props` under `METADATA_KEY`; the
service reads it back and builds its pre- and post-processing from it alone (point count,
normalisation, PointNet++ grouping, diffusion schedule, rotation layout), so it cannot drift from
what the model was trained with. `validate_metadata` names every missing or malformed field.
"""

from __future__ import annotations

import json
from typing import Any

from gdn_core.grasp_codec import ROTATIONS
from gdn_core.pointnet_groups import GroupingLevel
from gdn_core.schedule import DiffusionSchedule

METADATA_KEY = "gdn_metadata"
FORMAT_VERSION = 1
MODEL_KINDS = ("gdn", "euclidean", "cvae")

# field → (type, what it is)
REQUIRED_FIELDS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "format_version": (int, "version of this metadata layout"),
    "model_kind": (str, "gdn | euclidean | cvae"),
    "rotation": (str, "the grasp vector layout, see gdn_core.grasp_codec"),
    "num_points": (int, "points per cloud the encoder takes"),
    "preprocess": (dict, "arguments of gdn_core.pointcloud.preprocess_points"),
    "translation_scale": (float, "model-frame metres per normalised unit"),
    "model_frame": (str, "how the model frame is built from the camera-frame cloud"),
    "grouping": (list, "PointNet++ levels (GroupingLevel.to_metadata)"),
    "diffusion": ((dict, type(None)), "schedule (DiffusionSchedule.to_metadata); null for cvae"),
    "latent_dim": ((int, type(None)), "CVAE latent size; null otherwise"),
    "graphs": (dict, "encoder / generator graph files with their input and output names"),
    "gripper_version": (str, "gdn_core.gripper.GRIPPER_VERSION at training"),
    "dataset": (dict, "the training data: path, name, hash, object counts"),
    "training": (dict, "the training config and run: steps, wall time, device"),
}


# Fields later models carry; a model exported before one existed has its default.
OPTIONAL_FIELDS: dict[str, tuple[type, Any, str]] = {
    "table_points": (
        int,
        0,
        "the last N input points are the table plane's (gdn_core.table.cloud_with_table); "
        "0: the model knows the table from the view alone",
    ),
}


def validate_metadata(metadata: dict[str, Any]) -> None:
    """ValueError naming every missing or malformed field of a model's metadata."""
    problems = []
    for name, (kind, what) in REQUIRED_FIELDS.items():
        if name not in metadata:
            problems.append(f"missing {name!r} ({what})")
        elif not isinstance(metadata[name], kind) or isinstance(metadata[name], bool):
            problems.append(f"{name!r} must be {kind}, got {type(metadata[name]).__name__}")
    for name, (kind, _, what) in OPTIONAL_FIELDS.items():
        if name in metadata and (
            not isinstance(metadata[name], kind) or isinstance(metadata[name], bool)
        ):
            problems.append(f"{name!r} must be {kind} ({what})")
    if problems:
        raise ValueError("model metadata: " + "; ".join(problems))
    if metadata["format_version"] != FORMAT_VERSION:
        raise ValueError(
            f"model metadata format {metadata['format_version']}, this code reads {FORMAT_VERSION}"
        )
    if metadata["model_kind"] not in MODEL_KINDS:
        raise ValueError(f"model_kind must be one of {MODEL_KINDS}, got {metadata['model_kind']!r}")
    if metadata["rotation"] not in ROTATIONS:
        raise ValueError(f"rotation must be one of {ROTATIONS}, got {metadata['rotation']!r}")
    if metadata["model_kind"] == "cvae":
        if metadata["latent_dim"] is None:
            raise ValueError("a cvae model needs latent_dim")
    elif metadata["diffusion"] is None:
        raise ValueError(f"a {metadata['model_kind']} model needs its diffusion schedule")
    else:
        DiffusionSchedule.from_metadata(metadata["diffusion"])
    for level in metadata["grouping"]:
        GroupingLevel.from_metadata(level)
    for graph in ("encoder", "generator"):
        entry = metadata["graphs"].get(graph)
        if not isinstance(entry, dict) or not {"file", "inputs", "outputs"} <= set(entry):
            raise ValueError(f"graphs.{graph} must name its file, inputs and outputs")
    if "hash" not in metadata["dataset"]:
        raise ValueError("dataset must carry the training data's hash")


def knows_the_table(metadata: dict[str, Any]) -> bool:
    """Whether a model was trained on table-top scenes (`gdn data generate --preset table`, its
    training data or the extra data), or sees the table as points."""
    dataset = metadata.get("dataset", {})
    names = [dataset.get("name", "")] + [d.get("name", "") for d in dataset.get("extra", [])]
    return metadata.get("table_points", 0) > 0 or any(n.startswith("table") for n in names)


def metadata_to_json(metadata: dict[str, Any]) -> str:
    validate_metadata(metadata)
    return json.dumps(metadata, sort_keys=True)


def metadata_from_json(text: str) -> dict[str, Any]:
    metadata = json.loads(text)
    validate_metadata(metadata)
    return metadata


# The learned grasp evaluator beside a generator (`gdn_train.evaluator`, `gdn_inference.evaluator`):
# its graph file in the model folder, the key of its own metadata record in that graph, and the
# fields the record must hold.
EVALUATOR_FILE = "evaluator.onnx"
EVALUATOR_KEY = "gdn_evaluator"
EVALUATOR_FIELDS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "design": (str, "latent | crop | both (gdn_train.evaluator)"),
    "inputs": (list, "the graph's input names, in order"),
    "crop": (dict, "gdn_core.hand_crop arguments: num_points, box_min, box_max, scale"),
    "calibration": (dict, "Platt scaling of the logit: P = σ(a · logit + b)"),
    "generator_digest": (str, "metadata_digest of the generator whose latent it reads"),
    "training": (dict, "data, objects, grasps, wall time, figures on held-out views"),
}


def metadata_digest(metadata: dict[str, Any]) -> str:
    """SHA-256 of a model's metadata JSON: names the generator an evaluator was trained for."""
    import hashlib

    return hashlib.sha256(metadata_to_json(metadata).encode()).hexdigest()


def validate_evaluator_record(record: dict[str, Any]) -> None:
    """ValueError naming every missing or malformed field of an evaluator's record."""
    problems = [
        f"missing {name!r} ({what})" if name not in record else f"{name!r} must be {kind}"
        for name, (kind, what) in EVALUATOR_FIELDS.items()
        if name not in record or not isinstance(record[name], kind)
    ]
    if problems:
        raise ValueError("evaluator metadata: " + "; ".join(problems))
    calibration = record["calibration"]
    if not all(isinstance(calibration.get(k), float) for k in ("a", "b")):
        raise ValueError("evaluator metadata: calibration needs floats 'a' and 'b'")
