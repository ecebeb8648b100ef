"""Dataset figures: per category objects, candidates, success rates and the time each stage took."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gdn_data.loader import shard_paths


def dataset_stats(root: Path) -> dict:
    """Summary of a dataset folder: per-category rows and totals."""
    manifest = json.loads((root / "manifest.json").read_text())
    if "table" in manifest["config"]:
        return table_stats(root, manifest)
    rows = []
    for path in shard_paths(root):
        with np.load(path) as z:
            row = json.loads(str(z["summary"]))
            row["visible_fraction"] = float(np.mean(z["view_visible_fraction"]))
        rows.append(row)
    split_of = {o["object_id"]: o["split"] for o in manifest["objects"]}
    per_cat: dict[str, dict] = {}
    for r in rows:
        c = per_cat.setdefault(
            r["category"], {"objects": 0, "train": 0, "test": 0, "candidates": 0, "success": 0}
        )
        c["objects"] += 1
        c[split_of[r["object_id"]]] += 1
        c["candidates"] += r["num_candidates"]
        c["success"] += r["num_success"]
    for c in per_cat.values():
        c["candidates_per_object"] = c["candidates"] / c["objects"]
        c["success_per_object"] = c["success"] / c["objects"]
        c["success_rate"] = c["success"] / max(c["candidates"], 1)
    physics_s = sum(r["physics_s"] for r in rows)
    n_cand = sum(r["num_candidates"] for r in rows)
    return {
        "objects_done": len(rows),
        "objects_total": len(manifest["objects"]),
        "categories": dict(sorted(per_cat.items())),
        "candidates": n_cand,
        "success": sum(r["num_success"] for r in rows),
        "cpu_seconds": {
            k: sum(r[k] for r in rows) for k in ("candidates_s", "physics_s", "views_s")
        },
        "grasps_per_worker_s": n_cand / physics_s if physics_s else 0.0,
        "visible_fraction_mean": float(np.mean([r["visible_fraction"] for r in rows]))
        if rows
        else 0.0,
    }


def table_stats(root: Path, manifest: dict) -> dict:
    """Summary of a table-scene dataset: per category the candidates, the floating success rate
    and the success rate with the table present (over every rest), views and worker time."""
    split_of = {o["object_id"]: o["split"] for o in manifest["objects"]}
    per_cat: dict[str, dict] = {}
    seconds = 0.0
    for path in shard_paths(root):
        with np.load(path) as z:
            row = json.loads(str(z["summary"]))
            rest_labels, view_rest = z["rest_labels"], z["view_rest"]
        c = per_cat.setdefault(
            row["category"],
            {"objects": 0, "train": 0, "test": 0, "candidates": 0, "success": 0, "rests": 0,
             "rest_candidates": 0, "rest_success": 0, "table_views": 0},
        )  # fmt: skip
        c["objects"] += 1
        c[split_of[row["object_id"]]] += 1
        c["candidates"] += row["num_candidates"]
        c["success"] += row["num_success"]
        c["rests"] += len(rest_labels) - 1
        c["rest_candidates"] += (len(rest_labels) - 1) * rest_labels.shape[1]
        c["rest_success"] += int(rest_labels[1:].sum())
        c["table_views"] += int((view_rest > 0).sum())
        seconds += row["seconds"]
    for c in per_cat.values():
        c["candidates_per_object"] = c["candidates"] / c["objects"]
        c["success_rate"] = c["success"] / max(c["candidates"], 1)
        c["table_success_rate"] = c["rest_success"] / max(c["rest_candidates"], 1)
        c["table_success_per_rest"] = c["rest_success"] / max(c["rests"], 1)
    done = sum(c["objects"] for c in per_cat.values())
    return {
        "table": True,
        "objects_done": done,
        "objects_total": len(manifest["objects"]),
        "categories": dict(sorted(per_cat.items())),
        "worker_seconds": seconds,
        "worker_seconds_per_object": seconds / max(done, 1),
    }


def _format_table_stats(s: dict) -> str:
    lines = [
        f"objects: {s['objects_done']} / {s['objects_total']} (table scenes)",
        "",
        "| category | objects | train | test | candidates/object | floating success "
        "| success at rest, table present | successes per rest | table views |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, c in s["categories"].items():
        lines.append(
            f"| {name} | {c['objects']} | {c['train']} | {c['test']} | "
            f"{c['candidates_per_object']:.0f} | {100 * c['success_rate']:.1f} % | "
            f"{100 * c['table_success_rate']:.1f} % | {c['table_success_per_rest']:.0f} | "
            f"{c['table_views']} |"
        )
    lines += [
        "",
        f"worker seconds: {s['worker_seconds']:.0f} ({s['worker_seconds_per_object']:.1f} per "
        "object)",
    ]
    return "\n".join(lines)


def format_stats(s: dict) -> str:
    """A markdown table of dataset_stats."""
    if s.get("table"):
        return _format_table_stats(s)
    lines = [
        f"objects: {s['objects_done']} / {s['objects_total']}",
        "",
        "| category | objects | train | test | candidates/object | successes/object "
        "| success rate |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, c in s["categories"].items():
        lines.append(
            f"| {name} | {c['objects']} | {c['train']} | {c['test']} | "
            f"{c['candidates_per_object']:.0f} | {c['success_per_object']:.0f} | "
            f"{100 * c['success_rate']:.1f} % |"
        )
    cpu = s["cpu_seconds"]
    lines += [
        "",
        f"candidates: {s['candidates']}, successes: {s['success']}",
        f"worker seconds: candidates {cpu['candidates_s']:.0f}, physics {cpu['physics_s']:.0f}, "
        f"views {cpu['views_s']:.0f}",
        f"labelling throughput: {s['grasps_per_worker_s']:.1f} grasps per worker-second",
        f"mean visible-surface fraction per view: {s['visible_fraction_mean']:.2f}",
    ]
    return "\n".join(lines)


def relabel_agreement(
    root: Path,
    num_grasps: int = 1000,
    seed: int = 1,
    perturb_mm: float = 0.0,
    perturb_deg: float = 0.0,
) -> dict:
    """Relabel random stored candidates with another seed (and optionally a small pose
    perturbation: a uniform random translation ≤ perturb_mm, rotation ≤ perturb_deg) and report
    how often the physics test agrees with the stored label.

    A table-scene dataset: each chosen object's labels at a random rest (the table present),
    among the candidates whose open gripper clears that table (the others fail by geometry
    alone, whatever the physics), relabelled as the dataset labels them: the physics test AND
    clear of the table."""
    from gdn_core import so3
    from gdn_core.table import TablePlane, clears_plane
    from gdn_sim import objects, physics

    manifest = json.loads((root / "manifest.json").read_text())
    protocol = physics.ProtocolParams(**manifest["config"]["protocol"])
    specs = {o["object_id"]: objects.ObjectSpec.from_dict(o) for o in manifest["objects"]}
    rng = np.random.default_rng(seed)
    shards = shard_paths(root)
    # ~10 candidates from each of ≥ num_grasps / 10 random objects: every object's physics
    # (its convex pieces) is loaded once, and the sample still spans the categories
    num_objects = min(len(shards), max(1, num_grasps // 10))
    per_object = -(-num_grasps // num_objects)  # ceil: at least num_grasps in all
    chosen = sorted(rng.choice(len(shards), size=num_objects, replace=False))
    table = TablePlane.horizontal(0.0)
    agree, total, used = 0, 0, 0
    for path in (shards[k] for k in chosen):
        T_world_obj = None
        with np.load(path) as z:
            grasps, labels = z["grasps"].astype(float), z["labels"]
            pool = np.arange(len(grasps))
            if "rest_labels" in z.files:
                r = 1 + int(rng.integers(len(z["rest_labels"]) - 1))
                T_world_obj, labels = z["rest_T_world_obj"][r], z["rest_labels"][r]
                pool = np.flatnonzero(clears_plane(T_world_obj @ grasps, table, 0.0))
        if not len(pool):
            continue
        used += 1
        idx = rng.choice(pool, size=min(per_object, len(pool)), replace=False)
        T = grasps[idx].copy()
        if perturb_mm or perturb_deg:
            axis = rng.normal(size=(len(T), 3))
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            angle = np.deg2rad(perturb_deg) * rng.uniform(size=(len(T), 1))
            T[:, :3, :3] = T[:, :3, :3] @ so3.rotvec_to_rotmat(axis * angle)
            shift = rng.normal(size=(len(T), 3))
            shift *= (
                perturb_mm
                * 1e-3
                * rng.uniform(size=(len(T), 1))
                / np.linalg.norm(shift, axis=1, keepdims=True)
            )
            T[:, :3, 3] += shift
        spec = specs[path.stem]
        with physics.GraspPhysics(protocol) as sim:
            sim.load_object(objects.load_mesh(spec), parts=objects.load_convex_parts(spec))
            relabel = sim.evaluate(T, seed=int(rng.integers(2**31)))
        if T_world_obj is not None:
            relabel &= clears_plane(T_world_obj @ T, table, 0.0)
        agree += int(np.sum(relabel == labels[idx]))
        total += len(idx)
    return {"grasps": total, "objects": used, "agreement": agree / max(total, 1)}
