"""`gdn data generate`: objects → antipodal candidates → physics labels → partial views → shards.

Layout of a dataset folder (default `artifacts/data/<preset>/`):
- `manifest.json`  the configuration, the object catalogue with its train/test split; written first;
- `objects/<object_id>.npz`  one shard per finished object, written atomically (tmp + rename).

Resumable by construction: an object is done when its shard exists, so a rerun skips it. Every
random choice of an object is seeded from (config seed, object id), so the result does not depend
on the order or the number of workers.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from gdn_core.pointcloud import preprocess_points
from gdn_data.candidates import sample_antipodal_candidates
from gdn_data.config import DatasetConfig
from gdn_data.jobs import check_backend, run_jobs
from gdn_data.loader import save_shard, shards_sha256
from gdn_data.table_scenes import build_table_scenes
from gdn_sim import objects, physics, views


def object_seed(config_seed: int, object_id: str) -> int:
    """A per-object seed independent of processing order."""
    digest = hashlib.sha256(f"{config_seed}:{object_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def process_object(spec: objects.ObjectSpec, config: DatasetConfig, out_dir: Path) -> dict:
    """Build one object's shard; returns its summary row."""
    if config.table is not None:
        return _process_table_object(spec, config, out_dir)
    rng = np.random.default_rng(object_seed(config.seed, spec.object_id))
    mesh = objects.load_mesh(spec)
    t0 = time.perf_counter()
    grasps = sample_antipodal_candidates(mesh, rng, config.candidates)
    t1 = time.perf_counter()
    with physics.GraspPhysics(config.protocol) as sim:
        # exact convex pieces of the generated solid (no V-HACD: it thickens thin walls)
        sim.load_object(mesh, parts=objects.load_convex_parts(spec))
        labels = sim.evaluate(grasps, seed=int(rng.integers(2**31)))
    t2 = time.perf_counter()
    poses = views.sample_camera_poses(
        config.views_per_object, rng, width=config.image_size, height=config.image_size
    )
    points, T_world_camera, intrinsics, raw_counts, visible = [], [], [], [], []
    for T, K in poses:
        view = views.render_view(mesh, T, K)
        points.append(preprocess_points(view.points_camera, config.num_points))
        T_world_camera.append(T)
        intrinsics.append(K.as_array())
        raw_counts.append(len(view.points_camera))
        visible.append(views.visible_surface_fraction(mesh, view))
    t3 = time.perf_counter()
    row = {
        "object_id": spec.object_id,
        "category": spec.category,
        "num_candidates": len(grasps),
        "num_success": int(labels.sum()),
        "candidates_s": t1 - t0,
        "physics_s": t2 - t1,
        "views_s": t3 - t2,
    }
    _write_shard(
        out_dir,
        spec,
        row,
        grasps=grasps.astype(np.float32),
        labels=labels.astype(bool),
        view_points=np.stack(points).astype(np.float32),
        view_T_world_camera=np.stack(T_world_camera),
        view_intrinsics=np.stack(intrinsics),
        view_raw_counts=np.asarray(raw_counts),
        view_visible_fraction=np.asarray(visible),
    )
    return row


def _process_table_object(spec: objects.ObjectSpec, config: DatasetConfig, out_dir: Path) -> dict:
    """A table-scene shard (`gdn_data.table_scenes`): the floating fields plus the rests."""
    assert config.table is not None
    rng = np.random.default_rng(object_seed(config.seed, spec.object_id))
    t0 = time.perf_counter()
    scenes = build_table_scenes(
        objects.load_mesh(spec), objects.load_convex_parts(spec), config.table, config, rng
    )
    row = {
        "object_id": spec.object_id,
        "category": spec.category,
        "num_candidates": len(scenes.grasps),
        "num_success": int(scenes.labels.sum()),
        "num_success_at_rest": scenes.rest_labels[1:].sum(axis=1).tolist(),
        "seconds": time.perf_counter() - t0,
    }
    _write_shard(
        out_dir,
        spec,
        row,
        grasps=scenes.grasps.astype(np.float32),
        labels=scenes.labels.astype(bool),
        rest_T_world_obj=scenes.rest_T_world_obj,
        rest_labels=scenes.rest_labels.astype(bool),
        rest_probability=scenes.rest_probability,
        view_rest=scenes.view_rest,
        view_points=scenes.view_points,
        view_table_points=scenes.view_table_points,
        view_T_world_camera=scenes.view_T_world_camera,
        view_intrinsics=scenes.view_intrinsics,
        view_raw_counts=scenes.view_raw_counts,
    )
    return row


def _write_shard(out_dir: Path, spec: objects.ObjectSpec, row: dict, **arrays: np.ndarray) -> None:
    """Write the shard atomically (`gdn_data.loader.save_shard`)."""
    # (key order as it always was: spec, the arrays, summary)
    save_shard(
        out_dir / f"{spec.object_id}.npz",
        spec=json.dumps(spec.to_dict()),
        **arrays,
        summary=json.dumps(row),
    )


def _worker(args: tuple) -> dict:
    spec, config, out_dir = args
    return process_object(spec, config, out_dir)


def manifest_for(config: DatasetConfig, specs: list[objects.ObjectSpec]) -> dict:
    """The manifest of a configuration: its config and the catalogue `specs` with their split."""
    split = objects.split_train_test(specs, config.test_fraction, config.seed)
    return {
        "config": config.to_dict(),
        "objects": [dict(s.to_dict(), split=split[s.object_id]) for s in specs],
    }


def write_manifest(config: DatasetConfig, root: Path, specs: list[objects.ObjectSpec]) -> dict:
    """Write (or check) the manifest: the catalogue `specs` of this configuration and its split."""
    manifest = manifest_for(config, specs)
    path = root / "manifest.json"
    if path.exists():
        old = json.loads(path.read_text())
        if old["config"] != json.loads(json.dumps(manifest["config"])):
            raise ValueError(
                f"{path} was written by another configuration; use another --out or delete it"
            )
    else:
        root.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(manifest, indent=1))
    return manifest


def generation_order(manifest: dict) -> list[str]:
    """The object ids of a manifest in the order they are generated.

    The test split first: evaluation (and `gdn eval` of a shipped model on a new machine) can
    start before the training split is done. Within a split the categories are interleaved in
    proportion to their share (an object's key is its position within its category, as a
    fraction), so any prefix of the order (`--max-objects`) has every category's share.
    The labels do not depend on the order: each object has its own seed.
    """
    entries = manifest["objects"]
    counts = Counter((o["split"], o["category"]) for o in entries)
    seen: Counter[tuple[str, str]] = Counter()
    keyed = []
    for i, o in enumerate(entries):
        group = (o["split"], o["category"])
        keyed.append((o["split"] != "test", (seen[group] + 0.5) / counts[group], i, o["object_id"]))
        seen[group] += 1
    return [object_id for *_, object_id in sorted(keyed)]


def generate_dataset(
    config: DatasetConfig,
    root: Path,
    workers: int | None = None,
    max_objects: int | None = None,
    backend: str = "local",
) -> Path:
    """Generate (or resume) a dataset under root; returns root.

    max_objects: generate only the first N objects of `generation_order` (a balanced part of
    the catalogue; the manifest still lists all of it). A later run with a larger N, or
    none, goes on where this one stopped.
    backend: "local" (worker processes on this machine) or "ray" (the same per-object jobs as
    Ray tasks, on the cluster RAY_ADDRESS names, else a local Ray; `pip install
    'gdn-grasp[ray]'`). Each object has its own seed, so both write the same shards; root must
    be a folder every Ray node can write (a shared file system on a cluster).
    """
    if max_objects is not None and max_objects < 1:
        raise ValueError(f"max_objects must be at least 1, got {max_objects}")
    check_backend(backend)
    specs = config.catalogue()
    manifest = write_manifest(config, root, specs)
    out_dir = root / "objects"
    out_dir.mkdir(exist_ok=True)
    for stale in out_dir.glob(".*.tmp.npz"):  # half-written by an interrupted run
        stale.unlink()
    by_id = {s.object_id: s for s in specs}
    order = generation_order(manifest)[:max_objects]
    todo = [by_id[i] for i in order if not (out_dir / f"{i}.npz").exists()]
    desc = f"objects ({len(order) - len(todo)} of {len(order)} done before)"
    jobs = [(s, config, out_dir.resolve()) for s in todo]
    run_jobs(_worker, jobs, workers, desc, backend)
    return root


def dataset_hash(root: Path) -> str:
    """sha256 over the manifest and every shard (sorted): what a model records it was trained on."""
    return shards_sha256(root, "manifest.json")
