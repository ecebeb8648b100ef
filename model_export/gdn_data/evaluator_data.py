"""`gdn data evaluator`: the learned grasp evaluator's data, from the generator's own samples.

On-generator data (GraspGen's term): the evaluator must judge the grasps the service will rank,
so most of its examples are what the shipped generator proposes for a view, labelled by the
dataset's own physics test. Per view of a table-scene dataset (`gdn data generate --preset
table`: floating views and views of the object resting on the table), one shard row per grasp:

0. "guided": the service's sampler as it ships (DDIM(10) η=1 α=0.5 + guidance K=3 M=2, the
   table's term when the object rests on it);
1. "diverse": unguided DDIM(10) η=1 at temperature 1, the generator's wider spread;
2. "stored": the dataset's own candidates (antipodal and near-table), successes and failures
   balanced, labelled with the view's table (`rest_labels`);
3. "perturbed": stored successes moved 1–3 cm or turned 10–30° about the grasp centre (or both):
   hard negatives that look like good grasps, relabelled by physics (some still hold).

A label is the dataset's (`physics_labels`, which `gdn rank-check --refine` labels its grasps
with too): the floating-hand physics test holds the object, and, on the table, the open gripper
clears the table plane. Grasps and the cloud are stored in the model frame, as the
service sees them (the view's preprocessed object points; a table-aware model's table points are
not stored: the service adds them from the plane). `kept` is the service's verdict before ranking
(table filter and collision filter), so a ranking is judged on what it would rank.

Shards are per object (`<out>/objects/<object_id>.npz`), written atomically; a rerun skips the
finished ones. Each object has its own seed, so shards do not depend on the worker count, nor on
the backend (`gdn_data.jobs`: local worker processes, or Ray tasks with `--backend ray`).
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gdn_core import frames, so3
from gdn_core.gripper import GRASP_CENTRE_Z
from gdn_core.table import TABLE_MARGIN, TablePlane, clears_plane
from gdn_data.jobs import check_backend, run_jobs
from gdn_data.loader import save_shard, seen_views, shard_path, shards_sha256

SOURCES = ("guided", "diverse", "stored", "perturbed")


@dataclass(frozen=True)
class EvaluatorDataConfig:
    """Per object: `table_views` views on the table (spread over its rests) and
    `floating_views` floating ones; per view the grasps of each source."""

    data: str = "artifacts/data/table"
    model: str = "models/gdn-default"
    seed: int = 0
    table_views: int = 3
    floating_views: int = 1
    guided: int = 48
    diverse: int = 16
    stored: int = 32  # half successes, half failures where the view has both
    perturbed: int = 16
    perturb_translation: tuple[float, float] = (0.01, 0.03)  # m
    perturb_rotation_deg: tuple[float, float] = (10.0, 30.0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def perturb_poses(
    T_frame_hand: np.ndarray,
    rng: np.random.Generator,
    translation: tuple[float, float],
    rotation_deg: tuple[float, float],
) -> np.ndarray:
    """(n, 4, 4) poses moved by |Δt| ∈ translation (m), or turned by an angle ∈ rotation_deg
    about the grasp centre, or both (a third each), in random directions → (n, 4, 4)."""
    T = np.array(T_frame_hand, dtype=float)
    n = len(T)
    kind = rng.integers(0, 3, size=n)  # 0 move, 1 turn, 2 both
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    move = (kind != 1)[:, None] * direction * rng.uniform(*translation, size=(n, 1))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(*rotation_deg, size=n)) * (kind != 0)
    R_turn = so3.rotvec_to_rotmat(axis * angle[:, None])  # in the frame, about the grasp centre
    centre = T[:, :3, 3] + GRASP_CENTRE_Z * T[:, :3, 2]
    R_new = R_turn @ T[:, :3, :3]
    out = T.copy()
    out[:, :3, :3] = R_new
    out[:, :3, 3] = centre - GRASP_CENTRE_Z * R_new[:, :, 2] + move
    return out


def physics_labels(
    sim: Any,
    T_obj_hand: np.ndarray,
    T_world_hand: np.ndarray,
    on_table: bool,
    seed: int,
    first_index: int = 0,
) -> np.ndarray:
    """Success labels (n,) bool of grasps, the object's pose in `sim` (a loaded
    `gdn_sim.physics.GraspPhysics`): the floating-hand physics test holds the object (the grasps
    in the object frame, T_obj_hand (n, 4, 4)) and, on the table (the world's plane z = 0), the
    open gripper clears it (the grasps in the world frame, T_world_hand (n, 4, 4)). Grasp i draws
    its shake from (seed, first_index + i)."""
    ok = sim.evaluate(T_obj_hand, seed=seed, first_index=first_index)
    if on_table:
        ok &= clears_plane(T_world_hand, TablePlane.horizontal(0.0), 0.0)
    return ok


def _choose_views(view_rest: np.ndarray, usable: np.ndarray, cfg: EvaluatorDataConfig, rng):
    """Floating views and table views (round-robin over the rests) among the usable ones."""
    floating = np.flatnonzero((view_rest == 0) & usable)
    chosen = list(rng.permutation(floating)[: cfg.floating_views])
    by_rest = [
        rng.permutation(np.flatnonzero((view_rest == r) & usable)).tolist()
        for r in sorted(set(view_rest[view_rest > 0].tolist()))
    ]
    while len(chosen) < cfg.floating_views + cfg.table_views and any(by_rest):
        for views in by_rest:
            if views and len(chosen) < cfg.floating_views + cfg.table_views:
                chosen.append(views.pop())
    return [int(v) for v in chosen]


_MODEL: dict[str, Any] = {}


def _model(path: str) -> Any:
    from gdn_inference.model import GraspModel

    if path not in _MODEL:
        _MODEL[path] = GraspModel(path, threads=1)
    return _MODEL[path]


def object_rows(entry: dict[str, Any], cfg: EvaluatorDataConfig) -> dict[str, np.ndarray]:
    """Every labelled grasp of one object's chosen views, as flat arrays (see the module doc):
    per view `points` (V, P, 3), `table` (V, 4) (the plane n, offset in the model frame;
    zeros when floating), `view_rest` and `dataset_view` (V,) (its rest and its index among the
    dataset's views: with the dataset, the way back to the object frame), per grasp `view`,
    `T_model_hand`, `success`, `source`, `kept`."""
    from gdn_data.generate import object_seed
    from gdn_inference import filters
    from gdn_inference.sampling import (
        ModelView,
        sample_grasps,
        service_guidance,
        service_sampler,
    )
    from gdn_sim import objects, physics

    root = Path(cfg.data)
    manifest = json.loads((root / "manifest.json").read_text())
    protocol = physics.ProtocolParams(**manifest["config"]["protocol"])
    spec = objects.ObjectSpec.from_dict(entry)
    rng = np.random.default_rng([cfg.seed, object_seed(0, spec.object_id) % 2**32])
    with np.load(root / "objects" / f"{spec.object_id}.npz") as z:
        stored, view_points, view_T = (
            z["grasps"].astype(float),
            z["view_points"],
            z["view_T_world_camera"],
        )
        view_rest, rest_T_world_obj, rest_labels = (
            z["view_rest"],
            z["rest_T_world_obj"],
            z["rest_labels"],
        )
        seen = seen_views(z)
    usable = rest_labels.any(axis=1)[view_rest] & seen
    model = _model(cfg.model)
    # the service's sampler as it ships; the same at temperature 1, unguided
    guided = service_sampler(model.kind, guidance=service_guidance())
    diverse = dataclasses.replace(guided, temperature=1.0, guidance=None)
    table_world = TablePlane.horizontal(0.0)  # physics_labels' table
    fields = ("points", "table", "rest", "dataset_view", "view", "T", "success", "source", "kept")
    out: dict[str, list] = {k: [] for k in fields}
    with physics.GraspPhysics(protocol) as sim:
        sim.load_object(objects.load_mesh(spec), parts=objects.load_convex_parts(spec))
        for v in _choose_views(view_rest, usable, cfg, rng):
            r = int(view_rest[v])
            k = model.table_points
            # the object's first P − k points: the service's preprocess to the model's count
            points_model, T_camera_model = frames.points_camera_to_model(
                view_points[v][: len(view_points[v]) - k].astype(float), view_T[v]
            )
            T_world_model = view_T[v] @ T_camera_model
            T_obj_model = frames.invert_rigid(rest_T_world_obj[r]) @ T_world_model
            table_model = table_world.expressed_in(T_world_model) if r > 0 else None
            # 0.–1. the generator's own samples
            on_table = ModelView.encode(model, points_model, table_model)
            T_guided = sample_grasps(model, on_table, cfg.guided, guided, rng).T_model_hand
            alone = ModelView.encode(model, points_model)
            T_diverse = sample_grasps(model, alone, cfg.diverse, diverse, rng).T_model_hand
            # 2. stored candidates, successes and failures balanced
            labels = rest_labels[r]
            pos, neg = np.flatnonzero(labels), np.flatnonzero(~labels)
            half = cfg.stored // 2
            n_pos = min(len(pos), max(half, cfg.stored - len(neg)))
            pick = np.r_[
                rng.choice(pos, n_pos, replace=False),
                rng.choice(neg, min(len(neg), cfg.stored - n_pos), replace=False),
            ].astype(int)
            T_model_obj = frames.invert_rigid(T_obj_model)
            T_stored = T_model_obj @ stored[pick]
            # 3. hard negatives near stored successes
            base = rng.choice(pos, cfg.perturbed, replace=True)
            T_perturbed = perturb_poses(
                T_model_obj @ stored[base], rng, cfg.perturb_translation, cfg.perturb_rotation_deg
            )
            simulated = np.concatenate([T_guided, T_diverse, T_perturbed])
            seed = int(rng.integers(2**31))
            ok = physics_labels(
                sim, T_obj_model @ simulated, T_world_model @ simulated, r > 0, seed
            )
            n_g, n_d = len(T_guided), len(T_diverse)
            T_all = np.concatenate([T_guided, T_diverse, T_stored, T_perturbed])
            success = np.r_[ok[: n_g + n_d], labels[pick], ok[n_g + n_d :]]
            source = np.repeat(np.arange(4), [n_g, n_d, len(pick), len(T_perturbed)])
            kept = filters.clear_of_cloud(T_all, points_model)
            if table_model is not None:
                kept &= filters.above_table(T_all, table_model, TABLE_MARGIN)
            out["points"].append(points_model.astype(np.float32))
            out["rest"].append(r)
            out["dataset_view"].append(v)
            out["table"].append(
                np.r_[table_model.normal, table_model.offset] if table_model else np.zeros(4)
            )
            out["view"].append(np.full(len(T_all), len(out["points"]) - 1))
            out["T"].append(T_all.astype(np.float32))
            out["success"].append(success.astype(bool))
            out["source"].append(source.astype(np.int8))
            out["kept"].append(kept)
    if not out["points"]:
        return {}
    return {
        "points": np.stack(out["points"]),
        "table": np.stack(out["table"]),
        "view_rest": np.asarray(out["rest"]),
        "dataset_view": np.asarray(out["dataset_view"]),
        "view": np.concatenate(out["view"]),
        "T_model_hand": np.concatenate(out["T"]),
        "success": np.concatenate(out["success"]),
        "source": np.concatenate(out["source"]),
        "kept": np.concatenate(out["kept"]),
    }


def _worker(job: tuple[dict[str, Any], EvaluatorDataConfig, Path]) -> dict[str, Any]:
    entry, cfg, out = job
    rows = object_rows(entry, cfg)
    # an object without a usable view still gets a shard: the rerun must not retry it
    save_shard(shard_path(out, entry["object_id"]), **(rows or {"empty": np.zeros(0)}))
    return {"object_id": entry["object_id"], "grasps": len(rows.get("success", []))}


def generate_evaluator_data(
    cfg: EvaluatorDataConfig,
    out: Path,
    split: str = "all",
    workers: int | None = None,
    max_objects: int | None = None,
    progress: bool = True,
    backend: str = "local",
) -> Path:
    """Build (or resume) the shards of the `split` objects ("train", "test", "all") of
    cfg.data under out; `out/config.json` pins the configuration (a rerun with another fails).

    backend: "local" (worker processes) or "ray" (`gdn_data.jobs.run_jobs`: the same jobs as
    Ray tasks); each object has its own seed, so both write the same shards. On a Ray cluster
    cfg.data, cfg.model and out must be folders every node can reach."""
    check_backend(backend)
    out = Path(out)
    (out / "objects").mkdir(parents=True, exist_ok=True)
    config_path = out / "config.json"
    if config_path.exists():
        if json.loads(config_path.read_text()) != json.loads(json.dumps(cfg.to_dict())):
            raise ValueError(f"{out} was built with another configuration; use another --out")
    else:
        config_path.write_text(json.dumps(cfg.to_dict(), indent=1))
    root = Path(cfg.data)
    manifest = json.loads((root / "manifest.json").read_text())
    done = {p.stem for p in (root / "objects").glob("*.npz")}
    entries = [
        o for o in manifest["objects"] if split in (o["split"], "all") and o["object_id"] in done
    ][:max_objects]
    todo = [e for e in entries if not shard_path(out, e["object_id"]).exists()]
    # absolute paths: a Ray worker need not start in this folder (what they read is the same)
    where = dataclasses.replace(cfg, data=str(root.resolve()), model=str(Path(cfg.model).resolve()))
    jobs = [(e, where, out.resolve()) for e in todo]
    desc = f"evaluator data ({len(entries) - len(todo)} of {len(entries)} objects done before)"
    run_jobs(_worker, jobs, workers, desc, backend, progress)
    return out


def evaluator_data_record(out: Path) -> dict[str, Any]:
    """What a model trained on evaluator data records about it: the path, its configuration
    (the dataset and the generator whose grasps), and a sha256 over config.json and every shard
    (sorted): a resumed run must find the same."""
    config = json.loads((Path(out) / "config.json").read_text())
    return {
        "path": str(out),
        "data": config["data"],
        "model": config["model"],
        "hash": shards_sha256(Path(out), "config.json"),
    }


def load_evaluator_data(out: Path, object_ids: set[str] | None = None) -> list[dict[str, Any]]:
    """The shards (each a dict of arrays plus "object_id"), optionally only `object_ids`."""
    shards = []
    for path in sorted((Path(out) / "objects").glob("*.npz")):
        if path.name.startswith(".") or (object_ids is not None and path.stem not in object_ids):
            continue
        with np.load(path) as z:
            if "success" in z.files:
                shards.append({"object_id": path.stem, **{k: z[k] for k in z.files}})
    return shards


def label_balance(shards: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts and success rates per source and setting (floating / table), and overall."""
    count: Counter = Counter()
    positive: Counter = Counter()
    for s in shards:
        setting = np.where(s["view_rest"][s["view"]] > 0, "table", "floating")
        for src, name in enumerate(SOURCES):
            for place in ("floating", "table"):
                mask = (s["source"] == src) & (setting == place)
                count[(name, place)] += int(mask.sum())
                positive[(name, place)] += int(s["success"][mask].sum())
    rows = [
        {
            "source": name,
            "setting": place,
            "grasps": count[(name, place)],
            "success_rate": positive[(name, place)] / max(count[(name, place)], 1),
        }
        for name in SOURCES
        for place in ("floating", "table")
    ]
    total = sum(count.values())
    return {
        "objects": len(shards),
        "views": int(sum(len(s["points"]) for s in shards)),
        "grasps": total,
        "success_rate": sum(positive.values()) / max(total, 1),
        "rows": rows,
    }
