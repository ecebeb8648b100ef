"""`gdn train-evaluator`: train the evaluator designs, calibrate, measure, export the chosen one.

1. split: the evaluator data's objects by the table dataset's split; the training objects into
   fit and calibration (val_fraction, by object); the test objects are the held-out views;
2. examples: every shard's grasps with the generator's latents and hand crops;
3. per design: train on fit, Platt-calibrate on calibration views, score the held-out views;
4. measure on held-out views, over what the service ranks (its sampler's grasps that passed its
   filters): top-1 / 5 / 10 success and AP of the heuristic, each design, and design × heuristic;
   expected calibration error and the reliability rows of each design;
5. export the chosen design to <out>/evaluator.onnx with its record, the report beside it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from gdn_core import hand_crop
from gdn_core.logistic import sigmoid
from gdn_core.model_metadata import EVALUATOR_FILE, metadata_digest
from gdn_train.evaluator import (
    GRAPH_INPUTS,
    EvaluatorConfig,
    Examples,
    build_examples,
    expected_calibration_error,
    export_evaluator,
    fit_platt,
    predict_logits,
    ranking_metrics,
    train_network,
)

GUIDED = 0  # gdn_data.evaluator_data.SOURCES: the service's own sampler


def split_objects(ex: Examples, split: dict[str, str], val_fraction: float, seed: int):
    """(fit, calibration) object indices: the training objects, split by object."""
    train = np.array([i for i, o in enumerate(ex.object_ids) if split[o] == "train"])
    train = np.random.default_rng(seed).permutation(train)
    n_val = max(1, round(val_fraction * len(train)))
    return np.sort(train[n_val:]), np.sort(train[:n_val])


def load_sets(evaluator_data: list[Path]) -> tuple[list[dict[str, Any]], dict, dict]:
    """Every folder's shards; object → split, object → dataset name (each folder's dataset)."""
    from gdn_data.evaluator_data import load_evaluator_data

    shards, split, dataset = [], {}, {}
    for folder in evaluator_data:
        data_cfg = json.loads((Path(folder) / "config.json").read_text())
        manifest = json.loads((Path(data_cfg["data"]) / "manifest.json").read_text())
        name = manifest["config"]["name"]
        # a sensor copy's views (`gdn_data.sensor_views`) are other examples of the same
        # objects, on the same side of the split: their ids carry the preset
        suffix = f" ({manifest['sensor']['sensor']})" if "sensor" in manifest else ""
        name += suffix
        for o in manifest["objects"]:
            key = o["object_id"] + suffix
            if key in dataset and dataset[key] != name:
                raise ValueError(f"{key} is in both {dataset[key]} and {name}")
            split[key], dataset[key] = o["split"], name
        found = load_evaluator_data(folder)
        if not found:
            raise ValueError(f"{folder} holds no evaluator shards: gdn data evaluator first")
        shards += [{**shard, "object_id": shard["object_id"] + suffix} for shard in found]
    return shards, split, dataset


def heuristic_scores(ex: Examples, idx: np.ndarray) -> np.ndarray:
    """The service's hand-tuned score (`gdn_inference.ranking`) of the grasps idx."""
    from gdn_inference.ranking import score_grasps

    out = np.zeros(len(idx))
    views = ex.view[idx]
    for v in np.unique(views):
        pos = np.flatnonzero(views == v)
        out[pos] = score_grasps(ex.T_model_hand[idx[pos]].astype(np.float64), ex.points[v])
    return out


def train_evaluators(
    evaluator_data: list[Path],
    model_dir: Path,
    out: Path,
    designs: tuple[str, ...] = ("latent", "crop", "both"),
    chosen: str = "both",
    base: EvaluatorConfig = EvaluatorConfig(),
) -> dict[str, Any]:
    """Steps 1–5 of the module doc on the shards of every folder of evaluator_data (training
    objects of all of them train; each dataset's test split is its own held-out set); returns
    the report (also <out>/evaluator_report.json)."""
    from gdn_data.evaluator_data import label_balance
    from gdn_inference.model import GraspModel

    t_start = time.perf_counter()
    shards, split, dataset = load_sets([Path(f) for f in evaluator_data])
    model = GraspModel(model_dir, threads=1)
    # 1.–2.
    ex = build_examples(shards, model, base.crop_points)
    fit_obj, cal_obj = split_objects(ex, split, base.val_fraction, base.seed)
    fit, cal = ex.subset_objects(fit_obj), ex.subset_objects(cal_obj)
    ranked = (ex.source == GUIDED) & ex.kept
    cal_ranked = cal[ranked[cal]]
    held_out: dict[str, np.ndarray] = {}
    for name in sorted({dataset[o] for o in ex.object_ids}):
        objs = [i for i, o in enumerate(ex.object_ids) if dataset[o] == name and split[o] == "test"]
        if objs:
            held_out[name] = ex.subset_objects(np.array(objs))
    t_examples = time.perf_counter()
    # 3.–4.
    scores = {
        name: {"heuristic": heuristic_scores(ex, idx[ranked[idx]])}
        for name, idx in held_out.items()
    }
    calibration_rows, nets = [], {}
    for design in designs:
        cfg = replace(base, design=design)
        t0 = time.perf_counter()
        net, history = train_network(ex, fit, cfg)
        train_s = time.perf_counter() - t0
        a, b = fit_platt(predict_logits(net, ex, cal_ranked), ex.success[cal_ranked])
        for name, idx in held_out.items():
            r = idx[ranked[idx]]
            p = sigmoid(a * predict_logits(net, ex, r) + b)
            ece, reliability = expected_calibration_error(p, ex.success[r])
            p_all = sigmoid(a * predict_logits(net, ex, idx) + b)
            ece_all, _ = expected_calibration_error(p_all, ex.success[idx])
            scores[name][f"evaluator ({design})"] = p
            scores[name][f"evaluator ({design}) × heuristic"] = p * scores[name]["heuristic"]
            calibration_rows.append(
                {
                    "held_out": name,
                    "design": design,
                    "a": a,
                    "b": b,
                    "ece_ranked": ece,
                    "ece_all_sources": ece_all,
                    "reliability": reliability,
                    "train_s": train_s,
                    "final_loss": history[-1],
                }
            )
        nets[design] = (net, cfg, a, b)
    rows = [
        {"held_out": name, **row}
        for name, idx in held_out.items()
        for row in ranking_metrics(ex, idx[ranked[idx]], scores[name])
    ]
    report = {
        "evaluator_data": [str(f) for f in evaluator_data],
        "model": str(model_dir),
        "objects": {
            "fit": len(fit_obj),
            "calibration": len(cal_obj),
            **{f"held_out {n}": len(np.unique(ex.obj[idx])) for n, idx in held_out.items()},
        },
        "grasps": {
            "fit": len(fit),
            "calibration": len(cal),
            **{f"held_out {n}": len(idx) for n, idx in held_out.items()},
        },
        "label_balance": label_balance(shards),
        "ranking": rows,
        "calibration": calibration_rows,
        "examples_s": t_examples - t_start,
        "config": asdict(base),
        "chosen": chosen,
    }
    # 5.
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if chosen in nets:
        net, cfg, a, b = nets[chosen]
        chosen_rows = [r for r in rows if r["score"] == f"evaluator ({chosen})"]
        cal_rows = [r for r in calibration_rows if r["design"] == chosen]
        record = {
            "design": chosen,
            "inputs": GRAPH_INPUTS[chosen],
            "crop": {
                "num_points": cfg.crop_points,
                "box_min": list(hand_crop.CROP_BOX_MIN),
                "box_max": list(hand_crop.CROP_BOX_MAX),
                "scale": hand_crop.CROP_SCALE,
            },
            "calibration": {"method": "platt", "a": a, "b": b},
            "generator_digest": metadata_digest(model.metadata),
            "training": {
                "evaluator_data": report["evaluator_data"],
                "objects": report["objects"],
                "grasps": report["grasps"],
                "config": asdict(cfg),
                "train_s": cal_rows[0]["train_s"] if cal_rows else None,
                "held_out": {
                    r["held_out"]: {k: r[k] for k in ("top1", "top5", "top10", "ap")}
                    for r in chosen_rows
                },
                "ece_held_out": {r["held_out"]: r["ece_ranked"] for r in cal_rows},
            },
        }
        export_evaluator(net, cfg, record, out / EVALUATOR_FILE)
        import torch

        torch.save(
            {"state": net.state_dict(), "config": asdict(cfg), "record": record},
            out / "evaluator.pt",
        )
    plot_reliability(calibration_rows, out / "reliability.png")
    report["total_s"] = time.perf_counter() - t_start
    (out / "evaluator_report.json").write_text(json.dumps(report, indent=1))
    return report


def report_markdown(report: dict[str, Any]) -> str:
    """The ranking table (held-out views) and the calibration table of a report."""
    from gdn_train.metrics import markdown_table

    ranking = markdown_table(
        report["ranking"],
        [
            ("held_out", "held-out set", ""),
            ("score", "ranking", ""),
            ("top1", "top-1", ".1%"),
            ("top5", "top-5", ".1%"),
            ("top10", "top-10", ".1%"),
            ("mean", "mean of the ranked", ".1%"),
            ("ap", "AP", ".3f"),
            ("views", "views", "d"),
        ],
    )
    calibration = markdown_table(
        report["calibration"],
        [
            ("held_out", "held-out set", ""),
            ("design", "design", ""),
            ("ece_ranked", "ECE (ranked grasps)", ".3f"),
            ("ece_all_sources", "ECE (all sources)", ".3f"),
            ("a", "Platt a", ".2f"),
            ("b", "Platt b", ".2f"),
            ("train_s", "training (s)", ".0f"),
        ],
    )
    return f"{ranking}\n\n{calibration}\n"


def plot_reliability(calibration_rows: list[dict[str, Any]], png: Path) -> None:
    """Reliability diagram: per design, success rate against mean P in each bin (held-out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], color="grey", linestyle="--", label="calibrated")
    for row in calibration_rows:
        rel = row["reliability"]
        ax.plot(
            [r["p_mean"] for r in rel],
            [r["success"] for r in rel],
            marker="o",
            label=f"{row['held_out']}: {row['design']} (ECE {row['ece_ranked']:.3f})",
        )
    ax.set_xlabel("predicted P(success)")
    ax.set_ylabel("physics success rate")
    ax.set_title("Evaluator reliability, held-out views")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
