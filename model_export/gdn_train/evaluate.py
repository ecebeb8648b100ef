"""`gdn eval`: grasp quality of exported models, following the paper's protocol.

For every test-split object, V random stored views (default 5) and n grasps per view (default
100), each method samples grasps from the view's partial cloud through the product's own path
(`gdn_inference.model` + `gdn_inference.sampling`: onnxruntime and NumPy). The grasps go back to the
object frame (T_obj_hand = T_obj_camera · T_camera_model · T_model_hand) and are scored by:
- success: the dataset's own physics test (`gdn_sim.physics`, with the dataset's protocol);
- EMD to the ground truth: against n successful dataset grasps of the object resampled per view
  (`gdn_train.metrics.grasp_emd`);
- collision: the open gripper penetrating the full mesh (`gdn_train.metrics`).
The ground-truth row is the dataset's successful grasps, resampled and re-simulated with another
seed (its EMD is between two independent resamplings).

A method's rows on an object depend only on the protocol, that method (its name, settings and
model files) and the object's shard: the object's own seeded stream draws the views and the
reference sets, and each method then draws from a stream of its own (object, view, method name).
So a row does not change when other rows join or leave the evaluation, and a long evaluation
resumes: with a `rows_dir`, every finished (object, method) is saved there and a rerun evaluates
only what is missing — the objects an interrupted run did not reach, or a method added since.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import multiprocessing as mp
import os
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gdn_core import frames
from gdn_core.digest import file_sha256

GROUND_TRUTH = "ground truth"
SPLITS = ("test", "train", "all")
# Which views of a table-scene dataset (`gdn data generate --preset table`) are evaluated: those
# of the objects resting on the table, or the floating ones; a floating dataset has only those.
SCENES = ("floating", "table")


@dataclass(frozen=True)
class Method:
    """A row of the evaluation: a model folder and sampler settings (None for ground truth)."""

    name: str
    model_dir: str | None = None
    settings: Any = None  # gdn_inference.sampling.SamplerSettings


@dataclass(frozen=True)
class EvalConfig:
    data: str = "artifacts/data/default"
    split: str = "test"  # "test" | "train" | "all" (a validation dataset: every object)
    views: int = 5
    grasps: int = 100
    objects_per_category: int | None = None  # None: every object of the split
    seed: int = 0
    workers: int = 0  # 0: one per core
    methods: tuple[Method, ...] = field(default_factory=tuple)
    # every view seen from its camera rolled by this much about the optical axis (a camera
    # turned on its side: 90); the dataset's cameras and the training views are upright
    camera_roll_deg: float = 0.0
    scenes: str = "floating"

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        if self.scenes not in SCENES:
            raise ValueError(f"scenes must be one of {SCENES}, got {self.scenes!r}")


def paper_methods(
    gdn: Path, euclidean: Path | None = None, cvae: Path | None = None, full: bool = True
) -> tuple[Method, ...]:
    """The paper's rows: ground truth, GDN-DDPM α ∈ {1, 0.75, 0.5}, GDN-DDIM(10, quadratic),
    GDN-DDPM(0.75) + guidance K ∈ {0, 1, 3} × M ∈ {1, 2, 3}, DDIM(10) + guidance (K=3, M=2),
    GDN-Euclidean and the CVAE (when given); and the service's sampler, DDIM(10) with η = 1 at
    α = 0.5 (`gdn_inference.sampling.service_sampler`), alone and guided, and guided at α = 1.
    `full=False` keeps one guidance row per kind."""
    from gdn_inference.sampling import (
        GuidanceSettings,
        SamplerSettings,
        service_guidance,
        service_sampler,
    )

    service = service_sampler("gdn")
    rows = [Method(GROUND_TRUTH)]
    for alpha in (1.0, 0.75, 0.5):
        rows.append(
            Method(f"GDN DDPM α={alpha:g}", str(gdn), SamplerSettings("ddpm", temperature=alpha))
        )
    rows.append(Method("GDN DDIM(10)", str(gdn), SamplerSettings("ddim")))
    rows.append(Method(f"GDN DDIM(10) {_noise(service)}", str(gdn), service))
    grid = [(k, m) for k in (0, 1, 3) for m in (1, 2, 3)] if full else [(3, 2)]
    for k, m in grid:
        guided = SamplerSettings(
            "ddpm", temperature=0.75, guidance=GuidanceSettings(inner_steps=m, extra_steps=k)
        )
        rows.append(Method(f"GDN DDPM α=0.75 + guidance K={k} M={m}", str(gdn), guided))
    k3m2 = service_guidance()  # the paper's K = 3, M = 2: the service's guidance
    rows.append(
        Method(
            f"GDN DDIM(10) + {_guidance(k3m2)}", str(gdn), SamplerSettings("ddim", guidance=k3m2)
        )
    )
    for alpha in (service.temperature, 1.0):
        settings = dataclasses.replace(service, temperature=alpha, guidance=k3m2)
        rows.append(Method(_guided_ddim_name(settings), str(gdn), settings))
    if euclidean is not None:
        rows.append(
            Method(
                "GDN-Euclidean DDPM α=0.75",
                str(euclidean),
                SamplerSettings("ddpm", temperature=0.75),
            )
        )
    if cvae is not None:
        rows.append(Method("CVAE", str(cvae), SamplerSettings()))
    return tuple(rows)


# Tuning grids of the product's guided DDIM(10) (`gdn eval --rows NAME`), rows (η, α, K, M):
# how much fresh noise the ten jumps add (η) and its low temperature (α), then the guidance's
# extra steps at i = 0 (K) and inner steps (M) at η = 1.
DDIM_GRIDS = {
    "ddim-noise": tuple(
        (eta, alpha, 3, 2)
        for eta, alpha in (
            (0.0, 1.0),
            (0.5, 1.0),
            (0.5, 0.5),
            (1.0, 1.0),
            (1.0, 0.75),
            (1.0, 0.5),
            (1.0, 0.25),
        )
    ),
    "ddim-guidance": tuple(
        (1.0, alpha, k, m)
        for alpha in (0.75, 0.5)
        for k, m in ((0, 1), (1, 1), (3, 1), (3, 2), (3, 3), (5, 2))
    ),
}


HEADLINE = (
    GROUND_TRUTH,
    "GDN DDPM α=0.75 + guidance K=3 M=2",
    "GDN DDIM(10) + guidance K=3 M=2",
    "GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2",
    "GDN-Euclidean DDPM α=0.75",
    "CVAE",
)


def headline_methods(
    gdn: Path, euclidean: Path | None = None, cvae: Path | None = None
) -> tuple[Method, ...]:
    """The rows of the issue's targets, for the full protocol at a fraction of its cost: ground
    truth, the paper's guided DDPM and DDIM, the service's sampler guided, and the baselines."""
    return tuple(m for m in paper_methods(gdn, euclidean, cvae) if m.name in HEADLINE)


# The service's sampler, guided, without the evaluator's guidance (a paper row).
SERVICE_ROW = "GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2"


def service_methods(gdn: Path) -> tuple[Method, ...]:
    """Ground truth and the service's default sampler, as a request that leaves it out gets it
    (with the evaluator's guidance where the folder has an evaluator): a quick measure of a
    model as it ships."""
    from gdn_core.model_metadata import EVALUATOR_FILE
    from gdn_inference.sampling import service_guidance

    row = _paper_service_row(gdn)
    e = service_guidance(evaluator=(Path(gdn) / EVALUATOR_FILE).is_file()).evaluator
    return (Method(GROUND_TRUTH), row if e is None else _with_evaluator_guidance(row, e))


def _paper_service_row(gdn: Path) -> Method:
    """The paper rows' service sampler, guided, without the evaluator's guidance."""
    return next(m for m in paper_methods(gdn, full=False) if m.name == SERVICE_ROW)


def _with_evaluator_guidance(row: Method, e: Any) -> Method:
    """A guided row with the evaluator's guidance `e` (`EvaluatorGuidance`) added, named so."""
    from gdn_inference.sampling import describe_evaluator_guidance

    guidance = dataclasses.replace(row.settings.guidance, evaluator=e)
    return Method(
        f"{row.name} + {describe_evaluator_guidance(e)}",
        row.model_dir,
        dataclasses.replace(row.settings, guidance=guidance),
    )


def _noise(settings: Any) -> str:
    return f"η={settings.eta:g} α={settings.temperature:g}"


def _guidance(g: Any) -> str:
    return f"guidance K={g.extra_steps} M={g.inner_steps}"


def _guided_ddim_name(settings: Any) -> str:
    """e.g. "GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2" (a guided DDIM(10) row's name)."""
    return f"GDN DDIM(10) {_noise(settings)} + {_guidance(settings.guidance)}"


# Issue 32's lever 3 (`gdn eval --rows evaluator-guidance`, on a validation dataset): the
# service's sampler and guidance, with the learned evaluator's guidance at the loop's last guide
# calls (`gdn_inference.sampling.EvaluatorGuidance`), rows (calls, max_translation m,
# max_rotation °, differences).
EVALUATOR_GUIDANCE_GRID = (
    (3, 0.005, 5.0, "central"),
    (1, 0.005, 5.0, "central"),
    (3, 0.005, 5.0, "forward"),
    (1, 0.005, 5.0, "forward"),
    (2, 0.005, 5.0, "forward"),
)


def evaluator_guidance_methods(gdn: Path) -> tuple[Method, ...]:
    """Ground truth, the service's sampler, and it with each `EVALUATOR_GUIDANCE_GRID` row."""
    from gdn_inference.sampling import EvaluatorGuidance

    service = _paper_service_row(gdn)
    rows = [Method(GROUND_TRUTH), service]
    for calls, max_translation, max_rotation_deg, differences in EVALUATOR_GUIDANCE_GRID:
        e = EvaluatorGuidance(calls, max_translation, math.radians(max_rotation_deg), differences)
        rows.append(_with_evaluator_guidance(service, e))
    return tuple(rows)


def ddim_grid_methods(gdn: Path, grid: str) -> tuple[Method, ...]:
    """Ground truth and guided DDIM(10) over one of `DDIM_GRIDS`."""
    from gdn_inference.sampling import GuidanceSettings, SamplerSettings

    rows = [Method(GROUND_TRUTH)]
    for eta, alpha, k, m in DDIM_GRIDS[grid]:
        guidance = GuidanceSettings(inner_steps=m, extra_steps=k)
        settings = SamplerSettings("ddim", eta=eta, temperature=alpha, guidance=guidance)
        rows.append(Method(_guided_ddim_name(settings), str(gdn), settings))
    return tuple(rows)


def _test_objects(cfg: EvalConfig) -> list[dict[str, Any]]:
    manifest = json.loads((Path(cfg.data) / "manifest.json").read_text())
    done = {p.stem for p in (Path(cfg.data) / "objects").glob("*.npz")}
    chosen = [
        o
        for o in manifest["objects"]
        if cfg.split in (o["split"], "all") and o["object_id"] in done
    ]
    if cfg.objects_per_category is not None:
        per: dict[str, list] = defaultdict(list)
        for o in chosen:
            per[o["category"]].append(o)
        chosen = [o for objs in per.values() for o in objs[: cfg.objects_per_category]]
    if not chosen:
        raise ValueError(f"{cfg.data} has no finished {cfg.split!r} objects to evaluate")
    return chosen


_MODELS: dict[str, Any] = {}


def _model(model_dir: str) -> Any:
    from gdn_inference.model import GraspModel
    from gdn_inference.runtime import SERVICE_PRECISION

    if model_dir not in _MODELS:
        # the generator at the service's precision: the evaluation measures what ships
        _MODELS[model_dir] = GraspModel(model_dir, threads=1, precision=SERVICE_PRECISION)
    return _MODELS[model_dir]


def view_for_evaluation(
    points_camera: np.ndarray, T_obj_camera: np.ndarray, camera_roll_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(points_model (P, 3), T_obj_model (4, 4)) of a stored view (P, 3) seen from its camera
    (4, 4) rolled by `camera_roll_deg` about the optical axis."""
    T_camera_rolled = frames.roll_about_optical_axis(math.radians(camera_roll_deg))
    points_rolled = frames.transform_points(
        frames.invert_rigid(T_camera_rolled), np.asarray(points_camera, dtype=np.float64)
    )
    T_obj_rolled = T_obj_camera @ T_camera_rolled
    points_model, T_rolled_model = frames.points_camera_to_model(points_rolled, T_obj_rolled)
    return points_model, T_obj_rolled @ T_rolled_model


def evaluate_object(entry: dict[str, Any], cfg: EvalConfig) -> list[dict[str, Any]]:
    """Per-view rows (object, view, method, success, collision, EMD, sampling time).

    A view of an object resting on the table (`cfg.scenes == "table"`) is scored with that
    table: a grasp succeeds when the physics test holds it and its open gripper clears the table,
    `table_collision` counts those that reach into it, the GDN rows' guidance and the service's
    filter know the plane (as the service does from a request's `table`).
    """
    from gdn_core.table import TABLE_MARGIN, TablePlane, clears_plane
    from gdn_data.generate import object_seed
    from gdn_data.loader import seen_views
    from gdn_inference import filters
    from gdn_inference.sampling import ModelView, sample_grasps
    from gdn_inference.select import filter_and_rank
    from gdn_sim import objects, physics
    from gdn_train.metrics import grasp_emd, open_gripper_collisions, sample_equal_size

    root = Path(cfg.data)
    manifest = json.loads((root / "manifest.json").read_text())
    protocol = physics.ProtocolParams(**manifest["config"]["protocol"])
    spec = objects.ObjectSpec.from_dict(entry)
    with np.load(root / "objects" / f"{spec.object_id}.npz") as z:
        grasps, labels = z["grasps"].astype(np.float64), z["labels"]
        view_points, view_T = z["view_points"], z["view_T_world_camera"]
        seen = seen_views(z)
        if "view_rest" in z.files:
            view_rest, rest_T_world_obj = z["view_rest"], z["rest_T_world_obj"]
            rest_labels = z["rest_labels"]
        else:
            view_rest, rest_T_world_obj = np.zeros(len(view_points), int), np.eye(4)[None]
            rest_labels = labels[None]
    eligible = np.flatnonzero(view_rest > 0 if cfg.scenes == "table" else view_rest == 0)
    eligible = eligible[rest_labels.any(axis=1)[view_rest[eligible]]]
    eligible = eligible[seen[eligible]]  # not a sensor copy's refused views
    if len(eligible) == 0:
        return []
    mesh = objects.load_mesh(spec)
    stream = [cfg.seed, object_seed(0, spec.object_id) % 2**32]
    rng = np.random.default_rng(stream)
    if cfg.scenes == "floating" and len(eligible) == len(view_points):
        # (the draw of every evaluation before table scenes existed)
        views = rng.choice(len(view_points), size=min(cfg.views, len(view_points)), replace=False)
    else:
        views = rng.choice(eligible, size=min(cfg.views, len(eligible)), replace=False)
    table_world = TablePlane.horizontal(0.0)
    rows = []
    with physics.GraspPhysics(protocol) as sim:
        sim.load_object(mesh, parts=objects.load_convex_parts(spec))
        for v in views:
            r = int(view_rest[v])
            on_table = r > 0
            T_world_obj = rest_T_world_obj[r]
            successes = T_world_obj @ grasps[rest_labels[r]]  # in the view's world frame
            reference = sample_equal_size(successes, cfg.grasps, rng)
            for method in cfg.methods:
                # the method's own stream: its row does not depend on which other rows run
                method_rng = np.random.default_rng([*stream, int(v), _name_seed(method.name)])
                # a model that sees the table as points takes the object's first P − K points
                # (the stored points are in farthest-point order, as the service's preprocess)
                k = 0 if method.model_dir is None else _model(method.model_dir).table_points
                points_model, T_world_model = view_for_evaluation(
                    view_points[v][: len(view_points[v]) - k], view_T[v], cfg.camera_roll_deg
                )
                table_model = table_world.expressed_in(T_world_model) if on_table else None
                t0 = time.perf_counter()
                if method.model_dir is None:
                    T_world_hand = sample_equal_size(successes, cfg.grasps, method_rng)
                else:
                    model = _model(method.model_dir)
                    view = ModelView.encode(model, points_model, table_model)
                    T_model_hand = sample_grasps(
                        model, view, cfg.grasps, method.settings, method_rng
                    ).T_model_hand
                    T_world_hand = T_world_model @ T_model_hand
                sample_s = time.perf_counter() - t0
                T_obj_hand = frames.invert_rigid(T_world_obj) @ T_world_hand
                ok = sim.evaluate(T_obj_hand, seed=int(method_rng.integers(2**31)))
                collides = open_gripper_collisions(mesh, T_obj_hand, method_rng)
                clear_of_table = (
                    clears_plane(T_world_hand, table_world, 0.0)
                    if on_table
                    else np.ones(len(ok), bool)
                )
                ok = ok & clear_of_table
                # the service's post-processing on the same grasps (`select_grasps` runs the
                # same function): its table filter, its collision filter against the observed
                # cloud, then its ranking of the survivors, best first
                T_model_hand = frames.invert_rigid(T_world_model) @ T_world_hand
                keep = (
                    filters.above_table(T_model_hand, table_model, TABLE_MARGIN)
                    if on_table
                    else None
                )
                # (ranked by the model's learned evaluator when it has one, as the service)
                model = None if method.model_dir is None else _model(method.model_dir)
                evaluator = None if model is None else model.evaluator
                z_p = None if evaluator is None else model.encode_view(points_model, table_model)
                order, _, _ = filter_and_rank(
                    T_model_hand, points_model, keep, evaluator, z_p, table_model
                )
                nan = float("nan")
                rows.append(
                    {
                        "kept": len(order) / len(ok),
                        "kept_success": float(ok[order].mean()) if len(order) else nan,
                        "top1_success": float(ok[order[0]]) if len(order) else nan,
                        "top10_success": float(ok[order[:10]].mean()) if len(order) else nan,
                        "object_id": spec.object_id,
                        "category": spec.category,
                        "view": int(v),
                        "method": method.name,
                        "success": float(ok.mean()),
                        "collision": float(collides.mean()),
                        "table_collision": float(1.0 - clear_of_table.mean()),
                        "emd": grasp_emd(T_world_hand, reference),
                        "sample_s": sample_s,
                    }
                )
    return rows


def _worker(
    args: tuple[dict[str, Any], EvalConfig],
) -> tuple[str, tuple[str, ...], list[dict[str, Any]]]:
    entry, cfg = args
    return entry["object_id"], tuple(m.name for m in cfg.methods), evaluate_object(entry, cfg)


def _name_seed(name: str) -> int:
    """A method's stream, from its name: (object, view, name) seeds its draws."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")


def rows_key(cfg: EvalConfig, method: Method) -> str:
    """What a method's rows on an object depend on besides the object's shard: the protocol, the
    method (name, settings) and its model's files — not the other methods, which objects are
    chosen, nor the worker count."""
    protocol = {
        k: v
        for k, v in asdict(cfg).items()
        if k not in ("workers", "objects_per_category", "methods")
    }
    manifest = json.loads((Path(cfg.data) / "manifest.json").read_text())
    model = None
    if method.model_dir is not None:
        d = Path(method.model_dir)
        if not d.is_dir():
            raise ValueError(f"model folder {d} does not exist")
        model = {p.name: file_sha256(p) for p in sorted(d.iterdir()) if p.is_file()}
    blob = {
        "protocol": protocol,
        "dataset": manifest["config"],
        "method": {"name": method.name, "settings": _settings_dict(method.settings)},
        "model": model,
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


class _SavedRows:
    """One method's finished objects: rows_dir/<key>/<object_id>.json, with the shard's hash."""

    def __init__(self, rows_dir: Path, cfg: EvalConfig, method: Method):
        self.folder = rows_dir / rows_key(cfg, method)[:16]
        self.shards = Path(cfg.data) / "objects"

    def load(self, object_id: str) -> list[dict[str, Any]] | None:
        path = self.folder / f"{object_id}.json"
        if not path.exists():
            return None
        saved = json.loads(path.read_text())
        if saved["shard_sha256"] != file_sha256(self.shards / f"{object_id}.npz"):
            return None  # the object was regenerated since
        return saved["rows"]

    def save(self, object_id: str, rows: list[dict[str, Any]]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        shard = file_sha256(self.shards / f"{object_id}.npz")
        tmp = self.folder / f".{object_id}.json.tmp"
        tmp.write_text(json.dumps({"shard_sha256": shard, "rows": rows}))
        os.replace(tmp, self.folder / f"{object_id}.json")


def run_evaluation(
    cfg: EvalConfig, progress: bool = True, rows_dir: Path | None = None
) -> dict[str, Any]:
    """Evaluate every method on the test objects; returns the report (see `summarise_rows`).

    With rows_dir, each (object, method) is saved there as its object finishes, and those saved
    by an earlier run are not evaluated again: report["resumed_objects"] counts the objects that
    needed no work, report["resumed_rows"] the (object, method) pairs taken from earlier runs.
    """
    if not cfg.methods:
        raise ValueError("no methods to evaluate")
    names = [m.name for m in cfg.methods]
    if len(set(names)) != len(names):
        raise ValueError(f"method names must be unique (they seed the rows), got {names}")
    entries = _test_objects(cfg)
    saved = (
        {m.name: _SavedRows(rows_dir, cfg, m) for m in cfg.methods}
        if rows_dir is not None
        else None
    )
    found: dict[str, dict[str, list[dict[str, Any]]]] = defaultdict(dict)  # object → method → rows
    jobs = []
    for e in entries:
        missing = []
        for m in cfg.methods:
            done = saved[m.name].load(e["object_id"]) if saved is not None else None
            if done is None:
                missing.append(m)
            else:
                found[e["object_id"]][m.name] = done
        if missing:
            jobs.append((e, dataclasses.replace(cfg, methods=tuple(missing))))
    resumed_rows = sum(len(by_method) for by_method in found.values())
    workers = cfg.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    bar = tqdm(
        total=len(entries),
        initial=len(entries) - len(jobs),
        desc="eval objects",
        unit="obj",
        disable=not progress,
    )

    def finished(object_id: str, methods: tuple[str, ...], part: list[dict[str, Any]]) -> None:
        for name in methods:
            mine = [r for r in part if r["method"] == name]
            found[object_id][name] = mine
            if saved is not None:
                saved[name].save(object_id, mine)
        bar.update(1)

    if workers == 1:
        for job in jobs:
            finished(*_worker(job))
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap_unordered(_worker, jobs):
                finished(*result)
    bar.close()
    # the report's order must not depend on which objects finished first, nor on which rows were
    # saved: objects in catalogue order, then views in their drawn order, then methods
    rows: list[dict[str, Any]] = []
    for e in entries:
        by_method = found[e["object_id"]]
        rows += [r for group in zip(*(by_method[n] for n in names), strict=True) for r in group]
    report = summarise_rows(rows, names)
    report["config"] = {
        **{k: v for k, v in asdict(cfg).items() if k != "methods"},
        "methods": [
            {"name": m.name, "model_dir": m.model_dir, "settings": _settings_dict(m.settings)}
            for m in cfg.methods
        ],
    }
    report["wall_time_s"] = time.perf_counter() - t0  # this run's: resumed rows cost nothing
    report["resumed_objects"] = len(entries) - len(jobs)
    report["resumed_rows"] = resumed_rows
    report["rows"] = rows
    return report


def _settings_dict(settings: Any) -> dict[str, Any] | None:
    if settings is None:
        return None
    d = asdict(settings)
    if d.get("guidance"):
        step = d["guidance"]["step"]
        step["max_rotation_deg"] = math.degrees(step["max_rotation"])
    return d


def summarise_rows(rows: list[dict[str, Any]], methods: list[str]) -> dict[str, Any]:
    """Per method: success, EMD and collision (mean, std over views), per-category success."""
    from gdn_train.metrics import summarise

    by_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_method[r["method"]].append(r)
    summary = []
    for name in methods:
        rs = by_method.get(name, [])
        cats: dict[str, list[float]] = defaultdict(list)
        for r in rs:
            cats[r["category"]].append(r["success"])
        summary.append(
            {
                "method": name,
                "views": len(rs),
                "success": summarise([r["success"] for r in rs]),
                "emd": summarise([r["emd"] for r in rs]),
                "collision": summarise([r["collision"] for r in rs]),
                # rows saved before table scenes existed have no table (floating views)
                "table_collision": summarise([r.get("table_collision", 0.0) for r in rs]),
                **{
                    key: summarise([r[key] for r in rs])
                    for key in ("kept", "kept_success", "top1_success", "top10_success")
                },
                "sample_ms": 1000.0 * float(np.mean([r["sample_s"] for r in rs])) if rs else None,
                "success_by_category": {c: float(np.mean(v)) for c, v in sorted(cats.items())},
            }
        )
    return {"methods": summary}


def write_report(report: dict[str, Any], out_dir: Path, json_path: Path | None = None) -> Path:
    """results.md (table + per-category table), success.png, emd.png and the JSON."""
    from gdn_train.metrics import box_plot, markdown_table

    out_dir.mkdir(parents=True, exist_ok=True)
    table_rows = [
        {
            "method": m["method"],
            "success": m["success"]["mean"],
            "success_std": m["success"]["std"],
            "emd": m["emd"]["mean"],
            "emd_std": m["emd"]["std"],
            "collision": m["collision"]["mean"],
            "table_collision": m["table_collision"]["mean"],
            "sample_ms": m["sample_ms"],
            "views": m["views"],
        }
        for m in report["methods"]
    ]
    columns = [
        ("method", "method", ""),
        ("success", "success", ".1%"),
        ("success_std", "± (views)", ".1%"),
        ("emd", "EMD", ".3f"),
        ("emd_std", "± (views)", ".3f"),
        ("collision", "collision", ".1%"),
        ("table_collision", "table collision", ".1%"),
        ("sample_ms", "sampling ms / view", ".0f"),
        ("views", "views", "d"),
    ]
    rank_rows = [
        {"method": m["method"], **{k: m[k]["mean"] for k in ("kept", "kept_success",
                                                            "top1_success", "top10_success")},
         "success": m["success"]["mean"]}
        for m in report["methods"]
    ]  # fmt: skip
    rank_columns = [
        ("method", "method", ""),
        ("success", "all sampled", ".1%"),
        ("kept", "kept by the collision filter", ".1%"),
        ("kept_success", "kept: success", ".1%"),
        ("top10_success", "ranked top-10", ".1%"),
        ("top1_success", "ranked top-1", ".1%"),
    ]
    categories = sorted({c for m in report["methods"] for c in m["success_by_category"]})
    cat_rows = [{"method": m["method"], **m["success_by_category"]} for m in report["methods"]]
    cat_columns = [("method", "method", ""), *((c, c, ".0%") for c in categories)]
    text = (
        markdown_table(table_rows, columns)
        + "\n\nThe service's collision filter and ranking on the same grasps (success rates):\n\n"
        + markdown_table(rank_rows, rank_columns)
        + "\n\nSuccess by category:\n\n"
        + markdown_table(cat_rows, cat_columns)
        + "\n"
    )
    (out_dir / "results.md").write_text(text)
    rows = report["rows"]
    for metric, label in (("success", "success rate per view"), ("emd", "EMD per view")):
        groups = {
            m["method"]: [r[metric] for r in rows if r["method"] == m["method"]]
            for m in report["methods"]
        }
        box_plot(
            groups,
            label,
            f"{label} ({len(rows) // max(len(groups), 1)} views)",
            out_dir / f"{metric}.png",
        )
    json_path = json_path or out_dir / "results.json"
    json_path.write_text(json.dumps(report, indent=1))
    return out_dir / "results.md"


def sensor_comparison(reports: dict[str, dict[str, Any]]) -> str:
    """Markdown: per method, the success of all its samples, the ranked top-1 and top-10, on
    each sensor's views (`gdn eval --sensor`: reports keyed by preset, "ideal" first), and each
    sensor copy's refused views (requests the service would answer with a 4xx)."""
    from gdn_train.metrics import markdown_table

    names = list(reports)
    methods = [m["method"] for m in reports[names[0]]["methods"]]
    keys = (("success", "all sampled"), ("top1_success", "top-1"), ("top10_success", "top-10"))
    rows = []
    for method in methods:
        row: dict[str, Any] = {"method": method}
        for name in names:
            found = {m["method"]: m for m in reports[name]["methods"]}[method]
            for key, _ in keys:
                row[f"{key}:{name}"] = found[key]["mean"]
            row[f"views:{name}"] = found["views"]
        rows.append(row)
    columns = [("method", "method", "")]
    columns += [(f"{k}:{n}", f"{label} ({n})", ".1%") for k, label in keys for n in names]
    columns += [(f"views:{n}", f"views ({n})", "d") for n in names]
    refused = ", ".join(
        f"{n}: {r['sensor_views']['refused']} of {r['sensor_views']['views']} views refused"
        for n, r in reports.items()
        if "sensor_views" in r
    )
    return markdown_table(rows, columns) + (f"\n\nSensor copies: {refused}.\n" if refused else "\n")
