"""`gdn rank-check --refine 1,3`: does refinement (a request's `refine_steps`) make the ranked
grasps hold more often, on objects the generator and the evaluator never trained on?

Per held-out set (a table-scene dataset's `split` objects: the table preset's test split, the
novel-family presets'), for `objects` random objects × `views` random views of the object resting
on the table: the service's own selection (`gdn_inference.select.select_grasps`, the function
`POST /v1/grasps` runs, with the request defaults' sampler and guidance, the table known at
z = 0 as a request's `table.height` gives it, the learned evaluator's ranking) samples `grasps`
grasps once per refinement setting from the same seed, so every setting ranks (and refines) the
same samples. The ranked top-10 of each setting is labelled by the evaluator data's physics test
with the table present (`gdn_data.evaluator_data.physics_labels`); a grasp's shake is drawn from
(view, sample index), so a grasp the refinement left in place gets the label it had unrefined.

Reported per set and setting: top-1 and top-10 success, the evaluator's mean predicted P(success)
of them, how many of the ranked grasps moved, and the request's time in `select_grasps` and in
the refinement (ms, `grasps` grasps per request); standard errors over views (top-10: of the
per-view means), and the paired differences against no refinement. And per grasp: each grasp of
a refined top-10 that the refinement moved is labelled at its unrefined pose too (the same
sample, the same shake), its success and predicted P(success) before and after; and the unrefined
top-1 / top-10, in their unrefined order, at their refined poses ("in place": refinement without
ranking again).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

DEFAULT_SETS = (
    "artifacts/data/table",
    "artifacts/data/novel-table",
    "artifacts/data/novel-table-extra",
)
TOP_K = 10


@dataclass(frozen=True)
class RefineCheckConfig:
    model: str = "models/gdn-default"
    data: tuple[str, ...] = DEFAULT_SETS
    split: str = "test"
    objects: int = 30
    views: int = 2
    grasps: int = 100
    steps: tuple[int, ...] = (0, 1, 3)
    seed: int = 0
    latency_rounds: int = 20  # interleaved requests per setting on `gdn bench`'s mug view
    max_translation: float = 0.005
    max_rotation_deg: float = 3.0

    def __post_init__(self) -> None:
        if 0 not in self.steps:
            raise ValueError("steps must hold 0 (no refinement), the baseline")
        if any(s < 0 for s in self.steps):
            raise ValueError(f"steps must be ≥ 0, got {self.steps}")


def _service_sampler(model_kind: str, has_evaluator: bool):
    """The sampler and guidance of a request that leaves them at their defaults."""
    from gdn_service.pipeline import sampler_settings
    from gdn_service.schemas import GraspRequest

    return sampler_settings(GraspRequest(points=[[0.0, 0.0, 0.0]]), model_kind, has_evaluator)


def _objects(root: Path, split: str, count: int, rng: np.random.Generator) -> list[dict]:
    manifest = json.loads((root / "manifest.json").read_text())
    done = {p.stem for p in (root / "objects").glob("*.npz")}
    entries = [o for o in manifest["objects"] if o["split"] == split and o["object_id"] in done]
    if not entries:
        raise ValueError(f"{root} has no finished {split!r} objects")
    chosen = rng.choice(len(entries), size=min(count, len(entries)), replace=False)
    return [entries[k] for k in sorted(chosen)]


def check_view(
    sim: Any,
    model: Any,
    points_camera: np.ndarray,
    T_world_camera: np.ndarray,
    T_world_obj: np.ndarray,
    cfg: RefineCheckConfig,
    sampler: Any,
    view_seed: list[int],
) -> dict[int, dict[str, Any]]:
    """One view on the table: per refinement setting, the top-10's labels and predictions."""
    from gdn_core import frames
    from gdn_core.pose_refine import RefineSettings
    from gdn_core.table import TablePlane
    from gdn_data.evaluator_data import physics_labels
    from gdn_inference.select import Observation, SelectionSettings, TableFilter, select_grasps

    table = TableFilter(TablePlane.horizontal(0.0))
    T_obj_world = frames.invert_rigid(T_world_obj)
    label_seed = int(np.random.default_rng([*view_seed, 1]).integers(2**31))
    labels: dict[tuple[int, bytes], bool] = {}

    def label(j: int, T_world_hand: np.ndarray) -> bool:
        """Sample j's label at this pose (its shake: (label_seed, j), whatever the pose)."""
        key = (j, T_world_hand.tobytes())
        if key not in labels:
            ok = physics_labels(
                sim, (T_obj_world @ T_world_hand)[None], T_world_hand[None], True, label_seed, j
            )
            labels[key] = bool(ok[0])
        return labels[key]

    out: dict[int, dict[str, Any]] = {}
    unrefined = None  # steps 0's selection: every sampled pose and the ranked scores
    for steps in sorted(cfg.steps):
        refine = None
        if steps:
            refine = RefineSettings(
                steps=steps,
                max_translation=cfg.max_translation,
                max_rotation=math.radians(cfg.max_rotation_deg),
            )
        t0 = time.perf_counter()
        settings = SelectionSettings(cfg.grasps, sampler, table, refine=refine)  # the service's
        found = select_grasps(
            model,
            Observation(points_camera, T_world_camera),
            settings,
            np.random.default_rng(view_seed),  # the same samples for every setting
        )
        select_s = time.perf_counter() - t0
        if unrefined is None:
            unrefined = found
            score0 = dict(zip(found.order.tolist(), found.scores.tolist(), strict=True))
        top = found.order[:TOP_K]
        moved = np.array(
            [not np.array_equal(found.T_base_hand[j], unrefined.T_base_hand[j]) for j in top],
            dtype=bool,
        )
        # the moved grasps of the top-10 at their unrefined poses too: the same grasps, paired
        out[steps] = {
            "index": top.astype(int),
            "ranked": len(found.order),
            "refined": found.refined,
            "success": np.array([label(int(j), found.T_base_hand[j]) for j in top], bool),
            "predicted": found.scores[:TOP_K].astype(float),
            "moved": moved,
            "success_unrefined": np.array(
                [label(int(j), unrefined.T_base_hand[j]) for j in top[moved]], bool
            ),
            "predicted_unrefined": np.array([score0[int(j)] for j in top[moved]], float),
            # the unrefined top-10, in its order, at the refined poses ("in place")
            "success_in_place": np.array(
                [label(int(j), found.T_base_hand[j]) for j in unrefined.order[:TOP_K]], bool
            ),
            "select_s": select_s,
            "refine_s": found.seconds.refine,
        }
    return out


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return math.nan, math.nan
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan
    return float(x.mean()), se


def summarise(views: list[dict[str, Any]], steps: tuple[int, ...]) -> list[dict[str, Any]]:
    """Rows per (set, steps) and over all sets: means over the views with a ranked grasp."""
    rows = []
    names = sorted({v["set"] for v in views})
    for name in [*names, "all"]:
        chosen = [v for v in views if name in (v["set"], "all")]
        chosen = [v for v in chosen if all(v["by_steps"][s]["ranked"] for s in steps)]
        if not chosen:
            continue
        base_top1 = np.array([v["by_steps"][0]["success"][0] for v in chosen], dtype=float)
        base_top10 = np.array([v["by_steps"][0]["success"].mean() for v in chosen])
        for s in steps:
            r = [v["by_steps"][s] for v in chosen]
            top1 = np.array([x["success"][0] for x in r], dtype=float)
            top10 = np.array([x["success"].mean() for x in r])
            p1 = np.array([x["predicted"][0] for x in r])
            p10 = np.array([x["predicted"].mean() for x in r])
            t1, t1_se = _mean_se(top1)
            t10, t10_se = _mean_se(top10)
            d1, d1_se = _mean_se(top1 - base_top1)
            d10, d10_se = _mean_se(top10 - base_top10)
            moved_after = np.concatenate([x["success"][x["moved"]] for x in r]).astype(float)
            moved_before = np.concatenate([x["success_unrefined"] for x in r]).astype(float)
            pred_after = np.concatenate([x["predicted"][x["moved"]] for x in r])
            pred_before = np.concatenate([x["predicted_unrefined"] for x in r])
            pairs = len(moved_after)
            top1_in_place = np.array([x["success_in_place"][0] for x in r], dtype=float)
            top10_in_place = np.array([x["success_in_place"].mean() for x in r])
            p1_place, p1_place_se = _mean_se(top1_in_place - base_top1)
            p10_place, p10_place_se = _mean_se(top10_in_place - base_top10)
            change, change_se = _mean_se(moved_after - moved_before)
            rows.append(
                {
                    "set": name,
                    "refine_steps": s,
                    "views": len(chosen),
                    "objects": len({(v["set"], v["object_id"]) for v in chosen}),
                    "top1": t1,
                    "top1_se": t1_se,
                    "top10": t10,
                    "top10_se": t10_se,
                    "top10_grasps": int(sum(len(x["success"]) for x in r)),
                    "predicted_top1": float(p1.mean()),
                    "predicted_top10": float(p10.mean()),
                    "top1_change": d1,
                    "top1_change_se": d1_se,
                    "top10_change": d10,
                    "top10_change_se": d10_se,
                    "moved_share": float(
                        sum(x["refined"] for x in r) / max(sum(x["ranked"] for x in r), 1)
                    ),
                    # the top-10's moved grasps, each before and after (paired)
                    "moved_top10_grasps": pairs,
                    "moved_success_before": float(moved_before.mean()) if pairs else math.nan,
                    "moved_success_after": float(moved_after.mean()) if pairs else math.nan,
                    "moved_success_change": change,
                    "moved_success_change_se": change_se,
                    "moved_predicted_before": float(pred_before.mean()) if pairs else math.nan,
                    "moved_predicted_after": float(pred_after.mean()) if pairs else math.nan,
                    # the unrefined top-1 / top-10 refined in place, not ranked again
                    "top1_in_place": float(top1_in_place.mean()),
                    "top1_in_place_change": p1_place,
                    "top1_in_place_change_se": p1_place_se,
                    "top10_in_place": float(top10_in_place.mean()),
                    "top10_in_place_change": p10_place,
                    "top10_in_place_change_se": p10_place_se,
                    "ranked_per_view": float(np.mean([x["ranked"] for x in r])),
                    "select_ms": 1000 * float(np.mean([x["select_s"] for x in r])),
                    "refine_ms": 1000 * float(np.mean([x["refine_s"] for x in r])),
                    "refine_ms_median": 1000 * float(np.median([x["refine_s"] for x in r])),
                }
            )
    return rows


def run_refine_check(cfg: RefineCheckConfig, progress: bool = True) -> dict[str, Any]:
    """Every view of every set (module doc); {"config", "rows", "views", "wall_s"}."""
    from gdn_data.generate import object_seed
    from gdn_inference.model import GraspModel
    from gdn_inference.runtime import SERVICE_PRECISION
    from gdn_sim import objects, physics

    t_start = time.perf_counter()
    model = GraspModel(cfg.model, threads=1, precision=SERVICE_PRECISION)
    if model.evaluator is None:
        raise ValueError(f"{cfg.model} holds no evaluator.onnx: nothing to refine with")
    sampler = _service_sampler(model.kind, model.evaluator is not None)
    views: list[dict[str, Any]] = []
    for d, data in enumerate(cfg.data):
        root = Path(data)
        manifest = json.loads((root / "manifest.json").read_text())
        protocol = physics.ProtocolParams(**manifest["config"]["protocol"])
        rng = np.random.default_rng([cfg.seed, d])
        entries = _objects(root, cfg.split, cfg.objects, rng)
        for entry in tqdm(entries, desc=f"refine-check {root.name}", disable=not progress):
            spec = objects.ObjectSpec.from_dict(entry)
            with np.load(root / "objects" / f"{spec.object_id}.npz") as z:
                view_points, view_T = z["view_points"], z["view_T_world_camera"]
                view_rest, rest_T_world_obj = z["view_rest"], z["rest_T_world_obj"]
                rest_labels = z["rest_labels"]
            # views of the object resting on the table, in a rest where some grasp holds
            usable = np.flatnonzero((view_rest > 0) & rest_labels.any(axis=1)[view_rest])
            if not len(usable):
                continue
            obj_seed = object_seed(0, spec.object_id) % 2**32
            pick = np.random.default_rng([cfg.seed, obj_seed]).choice(
                usable, size=min(cfg.views, len(usable)), replace=False
            )
            with physics.GraspPhysics(protocol) as sim:
                sim.load_object(objects.load_mesh(spec), parts=objects.load_convex_parts(spec))
                for v in sorted(int(v) for v in pick):
                    by_steps = check_view(
                        sim,
                        model,
                        view_points[v].astype(np.float64),
                        view_T[v],
                        rest_T_world_obj[view_rest[v]],
                        cfg,
                        sampler,
                        [cfg.seed, obj_seed, v],
                    )
                    views.append(
                        {
                            "set": root.name,
                            "object_id": spec.object_id,
                            "view": v,
                            "by_steps": by_steps,
                        }
                    )
    rows = summarise(views, cfg.steps)
    return {
        "config": asdict(cfg),
        "rows": rows,
        "latency": request_latency(cfg) if cfg.latency_rounds else None,
        "views": [_view_json(v) for v in views],
        "wall_s": time.perf_counter() - t_start,
    }


def request_latency(cfg: RefineCheckConfig) -> dict[str, Any]:
    """The service's pipeline in process (`GraspPipeline.run`, one intra-op thread) on `gdn
    bench`'s request (its mug view, `grasps` grasps, the default sampler, guidance and table
    filter) with each refine_steps, interleaved round by round: per setting the median and p90
    of timings_ms.total and timings_ms.refine, and the median added to the unrefined request."""
    import os

    from gdn_eval.bench import bench_view
    from gdn_service.pipeline import GraspPipeline
    from gdn_service.schemas import GraspRequest
    from gdn_service.settings import ServiceSettings

    points, T, object_id = bench_view()
    pipeline = GraspPipeline(ServiceSettings(model_dir=cfg.model, max_refine_steps=max(cfg.steps)))
    base = dict(points=points.tolist(), camera_pose=T.tolist(), num_grasps=cfg.grasps, seed=0)
    requests = {s: GraspRequest(**base, refine_steps=s) for s in cfg.steps}
    for request in requests.values():  # warm-up
        pipeline.run(request)
    total: dict[int, list[float]] = {s: [] for s in cfg.steps}
    refine: dict[int, list[float]] = {s: [] for s in cfg.steps}
    load_before = os.getloadavg()
    for _ in range(cfg.latency_rounds):
        for s, request in requests.items():
            timings = pipeline.run(request).timings_ms
            total[s].append(timings.total)
            refine[s].append(timings.refine)
    median0 = float(np.median(total[0]))
    return {
        "view": object_id,
        "grasps": cfg.grasps,
        "rounds": cfg.latency_rounds,
        "load_average_1_5_15": [list(load_before), list(os.getloadavg())],
        "rows": [
            {
                "refine_steps": s,
                "total_ms_median": float(np.median(total[s])),
                "total_ms_p90": float(np.percentile(total[s], 90)),
                "refine_ms_median": float(np.median(refine[s])),
                "refine_ms_p90": float(np.percentile(refine[s], 90)),
                "added_ms_median": float(np.median(total[s])) - median0,
            }
            for s in cfg.steps
        ],
    }


def _view_json(view: dict[str, Any]) -> dict[str, Any]:
    return {
        "set": view["set"],
        "object_id": view["object_id"],
        "view": view["view"],
        "by_steps": {
            str(s): {
                "index": x["index"].tolist(),
                "ranked": x["ranked"],
                "refined": x["refined"],
                "success": x["success"].astype(int).tolist(),
                "predicted": [round(p, 5) for p in x["predicted"].tolist()],
                "moved": x["moved"].astype(int).tolist(),
                "success_unrefined": x["success_unrefined"].astype(int).tolist(),
                "predicted_unrefined": [round(p, 5) for p in x["predicted_unrefined"].tolist()],
                "success_in_place": x["success_in_place"].astype(int).tolist(),
                "select_ms": round(1000 * x["select_s"], 1),
                "refine_ms": round(1000 * x["refine_s"], 1),
            }
            for s, x in view["by_steps"].items()
        },
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    from gdn_train.metrics import markdown_table

    shown = [
        {
            **r,
            "top1_text": f"{r['top1']:.1%} ± {r['top1_se']:.1%}",
            "top10_text": f"{r['top10']:.1%} ± {r['top10_se']:.1%}",
            "change_text": (
                ""
                if r["refine_steps"] == 0
                else f"{r['top1_change']:+.1%} ± {r['top1_change_se']:.1%} / "
                f"{r['top10_change']:+.1%} ± {r['top10_change_se']:.1%}"
            ),
        }
        for r in rows
    ]
    columns = [
        ("set", "held-out set", ""),
        ("refine_steps", "refine_steps", "d"),
        ("views", "views", "d"),
        ("top1_text", "top-1 success", ""),
        ("top10_text", "top-10 success", ""),
        ("change_text", "change top-1 / top-10 (paired)", ""),
        ("predicted_top1", "predicted top-1", ".3f"),
        ("predicted_top10", "predicted top-10", ".3f"),
        ("moved_share", "ranked grasps moved", ".0%"),
        ("refine_ms", "refine ms / request", ".0f"),
        ("select_ms", "select ms / request", ".0f"),
    ]
    return markdown_table(shown, columns)


def latency_markdown(latency: dict[str, Any]) -> str:
    from gdn_train.metrics import markdown_table

    columns = [
        ("refine_steps", "refine_steps", "d"),
        ("total_ms_median", "request ms (median)", ".0f"),
        ("total_ms_p90", "p90", ".0f"),
        ("refine_ms_median", "refinement ms (median)", ".0f"),
        ("added_ms_median", "added ms (median)", ".0f"),
    ]
    return markdown_table(latency["rows"], columns)


def paired_markdown(rows: list[dict[str, Any]]) -> str:
    """The top-10's moved grasps, each labelled at its unrefined and its refined pose."""
    from gdn_train.metrics import markdown_table

    shown = [
        {
            **r,
            "before": f"{r['moved_success_before']:.1%}",
            "after": f"{r['moved_success_after']:.1%}",
            "change": f"{r['moved_success_change']:+.1%} ± {r['moved_success_change_se']:.1%}",
            "in_place": (
                f"{r['top1_in_place']:.1%} ({r['top1_in_place_change']:+.1%} ± "
                f"{r['top1_in_place_change_se']:.1%}) / {r['top10_in_place']:.1%} "
                f"({r['top10_in_place_change']:+.1%} ± {r['top10_in_place_change_se']:.1%})"
            ),
        }
        for r in rows
        if r["refine_steps"] > 0 and r["moved_top10_grasps"]
    ]
    columns = [
        ("set", "held-out set", ""),
        ("refine_steps", "refine_steps", "d"),
        ("moved_top10_grasps", "moved grasps (top-10)", "d"),
        ("before", "success unrefined", ""),
        ("after", "success refined", ""),
        ("change", "change (paired)", ""),
        ("moved_predicted_before", "predicted unrefined", ".3f"),
        ("moved_predicted_after", "predicted refined", ".3f"),
        ("in_place", "unrefined top-1 / top-10 refined in place (change)", ""),
    ]
    return markdown_table(shown, columns)
