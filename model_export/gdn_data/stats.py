"""Dataset figures: per category objects, candidates, success rates and the time each stage took."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def dataset_stats(root: Path) -> dict:
    """Summary of a dataset folder: per-category rows and totals."""
    manifest = json.loads((root / "manifest.json").read_text())
    rows = []
    for path in sorted((root / "objects").glob("*.npz")):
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
        "labelling_grasps_per_cpu_second": n_cand / physics_s if physics_s else 0.0,
        "visible_fraction_mean": float(np.mean([r["visible_fraction"] for r in rows]))
        if rows
        else 0.0,
    }


def format_stats(s: dict) -> str:
    """A markdown table of dataset_stats."""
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
        f"CPU seconds: candidates {cpu['candidates_s']:.0f}, physics {cpu['physics_s']:.0f}, "
        f"views {cpu['views_s']:.0f}",
        f"labelling throughput: {s['labelling_grasps_per_cpu_second']:.1f} grasps per CPU-second",
        f"mean visible-surface fraction per view: {s['visible_fraction_mean']:.2f}",
    ]
    return "\n".join(lines)
