"""Training batches the way the paper trains: B objects × G successful grasps, one view each.

Each object of a batch is seen through one of its stored views; its grasps are expressed in that
camera's frame and then in the model frame (`gdn_core.frames.model_frame_from_points`: the camera
rolled upright, origin at the mean of the preprocessed cloud), exactly as the service will build
it. The dataset's cameras are upright already, so their model frames have their orientation.

With `roll_about_optical_axis`, each view's model frame is also turned by a uniform random angle
about the optical axis (model z), points and grasps together: the frame of a camera rolled about
that axis (a roll keeps the camera centre and the visible surface; centring at the mean commutes
with it) had the model frame not been rolled upright. PointNet++ neighbourhoods depend only on
distances, so they are the unrolled view's.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gdn_core import frames
from gdn_core.table import TablePlane, cloud_with_table


@dataclass
class ObjectRecord:
    """One object's shard, in memory.

    A floating object's world frame is its object frame. A table-scene shard
    (`gdn_data.table_scenes`) has rests: each view sees the object in one of them, its world frame
    is that rest's table frame, and its successful grasps are those labelled with that table.
    """

    object_id: str
    category: str
    split: str
    grasps: np.ndarray  # (M, 4, 4) T_obj_hand
    labels: np.ndarray  # (M,) bool, floating
    view_points: np.ndarray  # (V, P, 3) preprocessed, camera frame
    view_T_world_camera: np.ndarray  # (V, 4, 4)
    view_rest: np.ndarray | None = None  # (V,) each view's rest; None: no rests
    rest_T_world_obj: np.ndarray | None = None  # (R, 4, 4)
    rest_labels: np.ndarray | None = None  # (R, M) bool
    # the sensor preset a sensor copy's views were observed through (`gdn_data.sensor_views`);
    # None: the views as rendered
    sensor: str | None = None

    @property
    def successes(self) -> np.ndarray:
        return self.grasps[self.labels]

    def view_successes(self, view: int) -> np.ndarray:
        """(k, 4, 4) T_world_hand of the grasps that succeed in the scene of `view`."""
        if self.view_rest is None:
            return self.successes
        r = int(self.view_rest[view])
        return self.rest_T_world_obj[r] @ self.grasps[self.rest_labels[r]]

    def views_with_successes(self) -> np.ndarray:
        """Indices of the views whose scene has at least one successful grasp."""
        if self.view_rest is None:
            return np.arange(len(self.view_points)) if self.labels.any() else np.zeros(0, int)
        return np.flatnonzero(self.rest_labels.any(axis=1)[self.view_rest])


def shard_paths(root: Path) -> list[Path]:
    """The finished object shards of a dataset, sorted. A shard being written (or left behind
    by an interrupted run) is a dot-file `.<id>.tmp.npz` and is not one of them."""
    return sorted(p for p in (root / "objects").glob("*.npz") if not p.name.startswith("."))


def shards_sha256(root: Path, header: str) -> str:
    """sha256 over the file `root/header` (a manifest, a configuration) and every finished
    shard of `root` (sorted, by name and bytes): what a model records about data it trained on."""
    h = hashlib.sha256((Path(root) / header).read_bytes())
    for path in shard_paths(Path(root)):
        h.update(path.name.encode())
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def shard_path(root: Path, object_id: str) -> Path:
    """Where the shard of `object_id` lives in a dataset (or evaluator-data) folder `root`."""
    return Path(root) / "objects" / f"{object_id}.npz"


def save_shard(path: Path, **arrays: Any) -> None:
    """Write a shard atomically: the dot-file `.<id>.tmp.npz` (which `shard_paths` skips)
    first, renamed to `path` once complete; the arrays in the order given."""
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def seen_views(shard: Any) -> np.ndarray:
    """(V,) bool: the views of a shard (an open npz) the service would serve — all of them but
    a sensor copy's refused ones (`gdn_data.sensor_views`)."""
    if "view_refused" in shard:
        return ~np.asarray(shard["view_refused"], dtype=bool)
    return np.ones(len(shard["view_points"]), dtype=bool)


def load_records(root: Path, split: str | None = None) -> list[ObjectRecord]:
    """All finished objects of a dataset (optionally one split), sorted by object id. Of a
    sensor copy (`gdn_data.sensor_views`), the views the service would refuse are left out."""
    manifest = json.loads((root / "manifest.json").read_text())
    split_of = {o["object_id"]: o["split"] for o in manifest["objects"]}
    sensor = manifest["sensor"]["sensor"] if "sensor" in manifest else None
    out = []
    for path in shard_paths(root):
        object_id = path.stem
        if split is not None and split_of.get(object_id) != split:
            continue
        with np.load(path) as z:
            spec = json.loads(str(z["spec"]))
            rests = "view_rest" in z.files
            seen = seen_views(z)
            out.append(
                ObjectRecord(
                    object_id=object_id,
                    category=spec["category"],
                    split=split_of[object_id],
                    grasps=z["grasps"].astype(np.float64),
                    labels=z["labels"],
                    view_points=z["view_points"][seen],
                    view_T_world_camera=z["view_T_world_camera"][seen],
                    view_rest=z["view_rest"][seen] if rests else None,
                    rest_T_world_obj=z["rest_T_world_obj"] if rests else None,
                    rest_labels=z["rest_labels"] if rests else None,
                    sensor=sensor,
                )
            )
    return out


@dataclass
class GraspBatch:
    """A training batch; everything in each object's model frame."""

    points: np.ndarray  # (B, P, 3) float32
    T_model_hand: np.ndarray  # (B, G, 4, 4) float64
    T_camera_model: np.ndarray  # (B, 4, 4)
    object_ids: list[str]
    view_indices: np.ndarray  # (B,)
    # each object's view's sensor preset (None: as rendered): with the view, what it shows
    sensors: list[str | None] | None = None


def view_in_model_frame(
    record: ObjectRecord, view: int, num_points: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points_model (P, 3), T_model_world (4, 4), T_camera_model (4, 4)) for one stored view
    (world: the object frame, or the view's table frame); num_points: its first P points only
    (the stored points are in farthest-point order: a prefix is the cloud preprocessed to P)."""
    points_model, T_camera_model = frames.points_camera_to_model(
        record.view_points[view][:num_points].astype(np.float64), record.view_T_world_camera[view]
    )
    T_model_obj = frames.invert_rigid(record.view_T_world_camera[view] @ T_camera_model)
    return points_model, T_model_obj, T_camera_model


class GraspBatchSampler:
    """Samples B objects (with ≥ 1 success) × G successful grasps, a random view per object among
    those whose scene has a success (with `roll_about_optical_axis`: rolled by a uniform random
    angle, see the module's doc)."""

    def __init__(
        self,
        records: list[ObjectRecord],
        objects_per_batch: int = 32,
        grasps_per_object: int = 32,
        roll_about_optical_axis: bool = False,
        table_points: int = 0,
        floating_share: float | None = None,
        sensor_records: list[ObjectRecord] | None = None,
        sensor_share: float = 0.0,
    ):
        self.records = [r for r in records if len(r.views_with_successes())]
        # views through a real camera and segmenter (`gdn_data.sensor_views`): with
        # probability sensor_share an object is seen through one of its sensor copies instead
        self.sensor_share = sensor_share
        by_id: dict[str, list[ObjectRecord]] = {}
        for r in sensor_records or []:
            if len(r.views_with_successes()):
                by_id.setdefault(r.object_id, []).append(r)
        self._sensor = [by_id.get(r.object_id, []) for r in self.records]
        if sensor_share and not any(self._sensor):
            raise ValueError("sensor_share > 0 but no sensor copy holds a training object")
        # a model that sees the table as points (`gdn_core.table.cloud_with_table`)
        self.table_points = table_points
        # table scenes: the share of objects seen floating (rest 0); None: any view alike
        self.floating_share = floating_share
        self._views = [r.views_with_successes() for r in self.records]
        if not self.records:
            raise ValueError("no object with a successful grasp: nothing to train on")
        self.objects_per_batch = objects_per_batch
        self.grasps_per_object = grasps_per_object
        self.roll_about_optical_axis = roll_about_optical_axis

    def sample(self, rng: np.random.Generator) -> GraspBatch:
        B, G = self.objects_per_batch, self.grasps_per_object
        replace = len(self.records) < B
        chosen = rng.choice(len(self.records), size=B, replace=replace)
        points, poses, T_cm, views, sensors = [], [], [], [], []
        for k in chosen:
            rec, candidates = self.records[k], self._views[k]
            if self._sensor[k] and rng.random() < self.sensor_share:
                rec = self._sensor[k][int(rng.integers(len(self._sensor[k])))]
                candidates = rec.views_with_successes()
            if rec.view_rest is None:  # (the draw every floating dataset was trained with)
                v = int(rng.integers(len(rec.view_points)))
            else:
                if self.floating_share is not None:
                    floating = rec.view_rest[candidates] == 0
                    want = rng.random() < self.floating_share
                    if (floating == want).any():  # else whichever kind the object has
                        candidates = candidates[floating == want]
                v = int(rng.choice(candidates))
            n_object = len(rec.view_points[v]) - self.table_points
            p_model, T_model_obj, T_camera_model = view_in_model_frame(rec, v, n_object)
            succ = rec.view_successes(v)
            pick = rng.choice(len(succ), size=G, replace=len(succ) < G)
            if self.roll_about_optical_axis:
                # the view from the camera rolled by the angle: the model frame turns with it
                T_model_rolled = frames.roll_about_optical_axis(rng.uniform(0.0, 2.0 * np.pi))
                p_model = p_model @ T_model_rolled[:3, :3]  # p_rolled = R⁻¹ p_model, R⁻¹ = Rᵀ
                T_model_obj = T_model_rolled.T @ T_model_obj  # a pure rotation: inverse = Rᵀ
                T_camera_model = T_camera_model @ T_model_rolled
            if self.table_points:
                table = None
                if rec.view_rest is not None and rec.view_rest[v] > 0:  # the table z = 0
                    T_world_model = frames.invert_rigid(T_model_obj)
                    table = TablePlane.horizontal(0.0).expressed_in(T_world_model)
                p_model = cloud_with_table(p_model, table, self.table_points)
            points.append(p_model.astype(np.float32))
            poses.append(T_model_obj @ succ[pick])
            T_cm.append(T_camera_model)
            views.append(v)
            sensors.append(rec.sensor)
        return GraspBatch(
            points=np.stack(points),
            T_model_hand=np.stack(poses),
            T_camera_model=np.stack(T_cm),
            object_ids=[self.records[k].object_id for k in chosen],
            view_indices=np.asarray(views),
            sensors=sensors,
        )
