"""`gdn data sensor-views`: a dataset's views seen again through a real camera and segmenter.

Every stored view is a perfect depth image cut out by a perfect mask. A sensor copy of a dataset
(`<data>/sensors/<preset>`, a dataset folder of its own) re-renders each view — the same object,
rest, camera and intrinsics — through a `gdn_sim.sensor` preset, and turns it into the cloud the
service would encode from it:

1. render: one depth image of the object (and the table, for a view of a rest), the true mask;
2. observe: the preset's depth camera and segmenter (`gdn_sim.sensor.observe`, the renderer's
   exact incidence for grazing dropout); the object's cloud is the noisy depth under the
   segmenter's mask, the table's the noisy depth of the other pixels that see the table;
3. clean: the service's cleaning (`gdn_inference.cleaning.clean_cloud`, its default settings),
   with the table plane z = 0 known on a rest (as a request that gives `table`), none floating;
4. preprocess: as the dataset's own views (`gdn_core.pointcloud.preprocess_points`).

A view whose request the service would refuse (the cleaning leaves too few points, or the mask
holds none) is kept in place, flagged in `view_refused`: `gdn_data.loader` and `gdn eval` skip
it and say how many. Grasps and labels are the source shard's (they are in the object frame and
do not depend on the camera), so `gdn train`, `gdn eval`, `gdn data evaluator` and `gdn
rank-check` take a sensor copy as they take the dataset. With `copies` > 1 each view is observed
that many times, each with its own noise (`view_source`: the source view of each).

Each object has its own noise stream (the config's seed and the object's id), so the copy does
not depend on the worker count; a rerun skips finished shards.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gdn_core.camera import Intrinsics, depth_to_points
from gdn_core.pointcloud import preprocess_points
from gdn_core.table import TablePlane
from gdn_data.jobs import check_backend, run_jobs
from gdn_data.loader import save_shard, shard_path
from gdn_data.table_scenes import table_mesh
from gdn_inference.cleaning import CleanedCloud, CleaningSettings, clean_cloud
from gdn_inference.errors import InputError
from gdn_sim import sensor as sensors
from gdn_sim import views

# The view arrays of a shard, copied per observation; the rest are the object's.
VIEW_FIELDS = ("view_rest", "view_T_world_camera", "view_intrinsics")
# A sensor copy's noise stream: (seed, object seed, this), apart from the dataset's own draws.
SENSOR_VIEWS_STREAM = 0x5E750


@dataclass(frozen=True)
class SensorViewsConfig:
    """data: the source dataset; sensor: a `gdn_sim.sensor.SENSORS` preset; copies: the
    observations of each view."""

    data: str = "artifacts/data/table"
    sensor: str = "d435"
    seed: int = 0
    copies: int = 1

    def __post_init__(self) -> None:
        sensors.sensor_named(self.sensor)  # ValueError naming the presets
        if self.copies < 1:
            raise ValueError(f"copies must be ≥ 1, got {self.copies}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def default_out(data: Path, sensor: str) -> Path:
    """Where a dataset's sensor copy lives: <data>/sensors/<preset>."""
    return Path(data) / "sensors" / sensor


def observe_view(
    mesh_world: trimesh.Trimesh,
    on_table: bool,
    T_world_camera: np.ndarray,
    intrinsics: Intrinsics,
    sensor: sensors.Sensor,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1–2 of the module's doc: (object points (n, 3), table points (m, 3)), camera
    frame, float32, as `sensor` returns them for the object (in its world frame) on the table
    z = 0 (`on_table`) or floating."""
    scene = trimesh.util.concatenate([mesh_world, table_mesh()]) if on_table else mesh_world
    render = views.cast_camera_rays(scene, T_world_camera, intrinsics)
    n_faces = len(mesh_world.faces)
    truth = (render.face_index >= 0) & (render.face_index < n_faces)
    table = render.face_index >= n_faces
    depth, mask = sensors.observe(
        render.depth, truth, intrinsics, sensor, rng, np.abs(render.cos_incidence)
    )
    object_points = depth_to_points(np.where(mask, depth, 0.0), intrinsics)
    table_points = depth_to_points(np.where(table & ~mask, depth, 0.0), intrinsics)
    return object_points, table_points


def service_cloud(
    points_camera: np.ndarray,
    T_world_camera: np.ndarray,
    table: TablePlane | None,
    num_points: int,
) -> tuple[np.ndarray, CleanedCloud]:
    """Steps 3–4 of the module's doc: (the model's input cloud (num_points, 3), camera frame,
    what the cleaning dropped) from a camera's object cloud (n, 3); InputError where the
    service would refuse it."""
    if len(points_camera) == 0:
        raise InputError("depth.mask", "holds no pixel with depth")
    cleaned = clean_cloud(points_camera, T_world_camera, table, CleaningSettings())
    return preprocess_points(cleaned.points_camera, num_points), cleaned


def sensor_shard(entry: dict[str, Any], cfg: SensorViewsConfig) -> dict[str, np.ndarray]:
    """One object's shard of the sensor copy: the source shard's object fields, its views
    observed `copies` times (the module's doc), and per observation `view_source`,
    `view_refused`, `view_removed` (n, 3: table, outliers, detached points the cleaning
    dropped) and `view_raw_counts` (the cloud's points before cleaning)."""
    from gdn_data.generate import object_seed
    from gdn_sim import objects

    root = Path(cfg.data)
    spec = objects.ObjectSpec.from_dict(entry)
    with np.load(root / "objects" / f"{spec.object_id}.npz") as z:
        shard = {k: z[k] for k in z.files}
    if "view_rest" not in shard:
        raise ValueError(f"{cfg.data} is not a table-scene dataset (its shards have no rests)")
    sensor = sensors.sensor_named(cfg.sensor)
    rng = np.random.default_rng(
        [cfg.seed, object_seed(0, spec.object_id) % 2**32, SENSOR_VIEWS_STREAM]
    )
    mesh = objects.load_mesh(spec)
    num_points = shard["view_points"].shape[1]
    n_table = shard["view_table_points"].shape[1]
    out: dict[str, list] = {
        k: [] for k in ("points", "table", "source", "refused", "removed", "raw")
    }
    world = [mesh.copy().apply_transform(T) for T in shard["rest_T_world_obj"]]
    for v in range(len(shard["view_points"])):
        r = int(shard["view_rest"][v])
        T_wc = shard["view_T_world_camera"][v]
        K = Intrinsics.from_array(shard["view_intrinsics"][v])
        plane = TablePlane.horizontal(0.0) if r > 0 else None
        for _ in range(cfg.copies):
            obj, tab = observe_view(world[r], r > 0, T_wc, K, sensor, rng)
            try:
                points, cleaned = service_cloud(obj, T_wc, plane, num_points)
                removed = [
                    cleaned.removed_table,
                    cleaned.removed_outliers,
                    cleaned.removed_detached,
                ]
                refused = False
            except InputError:
                points, removed, refused = np.zeros((num_points, 3)), [0, 0, 0], True
            table_points = (
                preprocess_points(tab, n_table) if r > 0 and len(tab) else np.zeros((n_table, 3))
            )
            out["points"].append(points)
            out["table"].append(table_points)
            out["source"].append(v)
            out["refused"].append(refused)
            out["removed"].append(removed)
            out["raw"].append(len(obj))
    source = np.asarray(out["source"])
    copied = {k: shard[k][source] for k in VIEW_FIELDS}
    kept = {k: shard[k] for k in shard if not k.startswith("view_") and k not in ("summary",)}
    return {
        **kept,
        **copied,
        "view_points": np.stack(out["points"]).astype(np.float32),
        "view_table_points": np.stack(out["table"]).astype(np.float32),
        "view_source": source,
        "view_refused": np.asarray(out["refused"], dtype=bool),
        "view_removed": np.asarray(out["removed"], dtype=np.int64),
        "view_raw_counts": np.asarray(out["raw"], dtype=np.int64),
    }


def _worker(job: tuple[dict[str, Any], SensorViewsConfig, Path]) -> dict[str, Any]:
    entry, cfg, out = job
    arrays = sensor_shard(entry, cfg)
    save_shard(shard_path(out, entry["object_id"]), **arrays)
    return {"object_id": entry["object_id"], "refused": int(arrays["view_refused"].sum())}


def generate_sensor_views(
    cfg: SensorViewsConfig,
    out: Path | None = None,
    split: str = "all",
    workers: int | None = None,
    progress: bool = True,
    backend: str = "local",
) -> Path:
    """Build (or resume) the sensor copy of every finished object of cfg.data's `split`
    ("train", "test", "all") under `out` (default `default_out`); its manifest is the source's
    plus a "sensor" record (the config; a rerun with another config fails)."""
    check_backend(backend)
    if split not in ("train", "test", "all"):
        raise ValueError(f"split must be train, test or all, got {split!r}")
    root = Path(cfg.data)
    out = Path(out) if out is not None else default_out(root, cfg.sensor)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    manifest = json.loads((root / "manifest.json").read_text())
    record = {**cfg.to_dict(), "data": str(root)}
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("sensor") != json.loads(json.dumps(record)):
            raise ValueError(f"{out} was built with another configuration; use another --out")
    else:
        manifest_path.write_text(json.dumps({**manifest, "sensor": record}, indent=1))
    done = {p.stem for p in (root / "objects").glob("*.npz") if not p.name.startswith(".")}
    entries = [
        o for o in manifest["objects"] if o["object_id"] in done and split in (o["split"], "all")
    ]
    todo = [e for e in entries if not shard_path(out, e["object_id"]).exists()]
    where = dataclasses.replace(cfg, data=str(root.resolve()))
    jobs = [(e, where, out.resolve()) for e in todo]
    desc = f"{cfg.sensor} views ({len(entries) - len(todo)} of {len(entries)} objects done before)"
    run_jobs(_worker, jobs, workers, desc, backend, progress)
    return out


def refusal_summary(out: Path) -> dict[str, Any]:
    """Views, refused views and the points the cleaning dropped, over a sensor copy's shards."""
    views_n = refused = 0
    removed = np.zeros(3, dtype=np.int64)
    raw = 0
    for path in sorted((Path(out) / "objects").glob("*.npz")):
        if path.name.startswith("."):
            continue
        with np.load(path) as z:
            views_n += len(z["view_refused"])
            refused += int(z["view_refused"].sum())
            removed += z["view_removed"].sum(axis=0)
            raw += int(z["view_raw_counts"].sum())
    return {
        "views": views_n,
        "refused": refused,
        "raw_points": raw,
        "removed_table": int(removed[0]),
        "removed_outliers": int(removed[1]),
        "removed_detached": int(removed[2]),
    }
