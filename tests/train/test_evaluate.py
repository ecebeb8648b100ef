"""`gdn eval` end to end on the --small dataset with the tiny exported models: the pipeline the
shipped model's table comes from cannot rot. Success is re-simulated, not assumed."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from gdn_core import frames
from gdn_data import loader
from gdn_inference.sampling import GuidanceSettings, SamplerSettings
from gdn_train.evaluate import (
    GROUND_TRUTH,
    EvalConfig,
    Method,
    rows_key,
    run_evaluation,
    view_for_evaluation,
    write_report,
)

pytestmark = pytest.mark.slow  # the --small dataset and the session's tiny exported models


def small_config(small_dataset, methods, views=1, grasps=4) -> EvalConfig:
    """One test object of each category, in this process: quick rows."""
    return EvalConfig(
        data=str(small_dataset),
        views=views,
        grasps=grasps,
        objects_per_category=1,
        workers=1,
        methods=tuple(methods),
    )


@pytest.fixture(scope="module")
def records_small(small_dataset):
    return loader.load_records(small_dataset)


@pytest.fixture(scope="module")
def report(small_dataset, exported_models):
    gdn = str(exported_models["gdn"])
    methods = (
        Method(GROUND_TRUTH),
        Method("ddim", gdn, SamplerSettings()),
        Method("ddpm", gdn, SamplerSettings("ddpm", temperature=0.75)),
        Method("guided", gdn, SamplerSettings(guidance=GuidanceSettings(2, 1))),
        Method("euclidean", str(exported_models["euclidean"]), SamplerSettings()),
        Method("cvae", str(exported_models["cvae"]), SamplerSettings()),
    )
    cfg = small_config(small_dataset, methods, grasps=6)
    return run_evaluation(cfg, progress=False)


def test_every_method_is_scored_on_every_test_object(report, small_dataset):
    manifest = json.loads((small_dataset / "manifest.json").read_text())
    test_objects = {o["object_id"] for o in manifest["objects"] if o["split"] == "test"}
    names = [m["method"] for m in report["methods"]]
    assert names == [GROUND_TRUTH, "ddim", "ddpm", "guided", "euclidean", "cvae"]
    for m in report["methods"]:
        assert m["views"] == len(test_objects)  # one per category, one view each
        assert set(m["success_by_category"]) == {o.split("_")[0] for o in test_objects}
    assert {r["object_id"] for r in report["rows"]} == test_objects
    for r in report["rows"]:
        assert 0.0 <= r["kept"] <= 1.0
        if r["kept"] > 0:  # the ranked subsets are subsets of the scored grasps
            assert 0.0 <= r["top1_success"] <= 1.0 and 0.0 <= r["top10_success"] <= 1.0


def test_ground_truth_beats_untrained_models(report):
    by_name = {m["method"]: m for m in report["methods"]}
    gt = by_name[GROUND_TRUTH]
    # the dataset's successful grasps, re-simulated with another seed, mostly hold again
    assert gt["success"]["mean"] >= 0.8
    assert gt["collision"]["mean"] <= 0.05
    for name in ("ddim", "ddpm", "guided", "euclidean", "cvae"):
        # 12 training steps: the grasps are nowhere near the objects' grasp distribution
        assert by_name[name]["emd"]["mean"] > gt["emd"]["mean"], name
        assert by_name[name]["success"]["mean"] < gt["success"]["mean"], name


def test_the_report_files(report, tmp_path):
    table = write_report(report, tmp_path / "eval", tmp_path / "all.json")
    text = table.read_text()
    assert "| ground truth |" in text and "Success by category" in text
    assert "ranked top-1" in text and "kept by the collision filter" in text
    for png in ("success.png", "emd.png"):
        assert (tmp_path / "eval" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / "all.json").read_text())
    assert len(saved["rows"]) == len(report["rows"])
    assert saved["config"]["methods"][3]["settings"]["guidance"]["inner_steps"] == 2


def test_an_interrupted_evaluation_resumes_from_its_saved_objects(
    small_dataset, exported_models, tmp_path
):
    ddim = Method("ddim", str(exported_models["gdn"]), SamplerSettings())
    cfg = small_config(small_dataset, (Method(GROUND_TRUTH), ddim))
    rows_dir = tmp_path / "rows"
    first = run_evaluation(cfg, progress=False, rows_dir=rows_dir)
    objects = {r["object_id"] for r in first["rows"]}
    folders = sorted(rows_dir.iterdir())  # one per method
    assert len(folders) == 2 and first["resumed_objects"] == first["resumed_rows"] == 0
    assert all({p.stem for p in f.glob("*.json")} == objects for f in folders)
    # as if interrupted: one object's rows never written (both methods); another's marked to
    # see that it is reused
    saved = sorted(folders[0].glob("*.json"))
    for f in folders:
        (f / saved[0].name).unlink()
    marked = json.loads(saved[1].read_text())
    marked["rows"][0]["success"] = -1.0
    saved[1].write_text(json.dumps(marked))
    second = run_evaluation(cfg, progress=False, rows_dir=rows_dir)
    assert second["resumed_objects"] == len(objects) - 1
    assert second["resumed_rows"] == 2 * (len(objects) - 1)
    expected = [dict(r) for r in first["rows"]]
    # the marked row: that object's first row of the method whose folder was marked
    mark = marked["rows"][0]
    k = next(
        i
        for i, r in enumerate(expected)
        if (r["object_id"], r["method"], r["view"]) == (saved[1].stem, mark["method"], mark["view"])
    )
    expected[k]["success"] = -1.0

    def untimed(rows):  # as JSON text: NaN (no kept grasp) equals NaN
        return json.dumps([{key: v for key, v in r.items() if key != "sample_s"} for r in rows])

    # the re-evaluated object came out as before: each object has its own seeded stream
    assert untimed(second["rows"]) == untimed(expected)
    # another protocol does not reuse them
    other = run_evaluation(dataclasses.replace(cfg, grasps=3), progress=False, rows_dir=rows_dir)
    assert other["resumed_objects"] == 0


def test_a_method_added_later_is_the_only_one_evaluated(small_dataset, exported_models, tmp_path):
    gdn = str(exported_models["gdn"])
    ddim = Method("ddim", gdn, SamplerSettings())
    ddpm = Method("ddpm", gdn, SamplerSettings("ddpm", temperature=0.75))
    cfg = small_config(small_dataset, (Method(GROUND_TRUTH), ddim), views=2)
    rows_dir = tmp_path / "rows"
    first = run_evaluation(cfg, progress=False, rows_dir=rows_dir)
    n_objects = len({r["object_id"] for r in first["rows"]})
    # mark the saved ddim rows: a rerun that evaluated them again would not carry the mark
    for path in (rows_dir / rows_key(cfg, ddim)[:16]).glob("*.json"):
        saved = json.loads(path.read_text())
        for r in saved["rows"]:
            r["success"] = -1.0
        path.write_text(json.dumps(saved))
    grown = dataclasses.replace(cfg, methods=(Method(GROUND_TRUTH), ddpm, ddim))
    second = run_evaluation(grown, progress=False, rows_dir=rows_dir)
    assert second["resumed_rows"] == 2 * n_objects and second["resumed_objects"] == 0
    by_method = {m: [r for r in second["rows"] if r["method"] == m] for m in ("ddim", "ddpm")}
    assert all(r["success"] == -1.0 for r in by_method["ddim"])
    assert all(r["success"] >= 0.0 for r in by_method["ddpm"])
    # the rows come in the methods' order within each view, whichever were saved
    methods = [r["method"] for r in second["rows"]]
    assert methods == [GROUND_TRUTH, "ddpm", "ddim"] * (len(methods) // 3)
    # the new row is the one an evaluation of it alone gives
    alone = run_evaluation(dataclasses.replace(cfg, methods=(ddpm,)), progress=False)

    def untimed(rows):  # as JSON text: NaN (no kept grasp) equals NaN
        return json.dumps([{key: v for key, v in r.items() if key != "sample_s"} for r in rows])

    assert untimed(alone["rows"]) == untimed(by_method["ddpm"])


def test_a_row_does_not_depend_on_the_other_rows(small_dataset, exported_models):
    from gdn_train.evaluate import _test_objects, evaluate_object

    gdn = str(exported_models["gdn"])
    guided = Method("guided", gdn, SamplerSettings(guidance=GuidanceSettings(2, 1)))
    cfg = EvalConfig(data=str(small_dataset), views=2, grasps=6, methods=(guided,))
    entry = _test_objects(cfg)[0]
    alone = evaluate_object(entry, cfg)
    among = evaluate_object(
        entry,
        dataclasses.replace(
            cfg,
            # guided first: the rows after it must not change the next view's draws either
            methods=(guided, Method(GROUND_TRUTH), Method("ddpm", gdn, SamplerSettings("ddpm"))),
        ),
    )
    mine = [r for r in among if r["method"] == "guided"]
    assert len(mine) == len(alone) == 2
    for a, b in zip(alone, mine, strict=True):
        for key in ("view", "success", "collision", "emd"):
            assert a[key] == b[key], key
    with pytest.raises(ValueError, match="unique"):
        run_evaluation(dataclasses.replace(cfg, methods=(guided, guided)), progress=False)


def test_a_rolled_camera_sees_the_same_model_frame_cloud(records_small):
    rec = records_small[0]
    upright, T_obj_model = view_for_evaluation(rec.view_points[0], rec.view_T_world_camera[0])
    world = frames.transform_points(rec.view_T_world_camera[0], rec.view_points[0].astype(float))
    np.testing.assert_allclose(frames.transform_points(T_obj_model, upright), world, atol=1e-9)
    for roll in (90.0, 180.0, -30.0):
        turned, T_obj_turned = view_for_evaluation(
            rec.view_points[0], rec.view_T_world_camera[0], camera_roll_deg=roll
        )
        # the model frame is the upright camera's, whatever the camera's roll
        np.testing.assert_allclose(turned, upright, atol=1e-9)
        np.testing.assert_allclose(T_obj_turned, T_obj_model, atol=1e-12)


def test_a_camera_roll_leaves_every_row_as_it_was(small_dataset, exported_models):
    from gdn_train.evaluate import _test_objects, evaluate_object

    cfg = EvalConfig(
        data=str(small_dataset),
        views=1,
        grasps=6,
        methods=(
            Method(GROUND_TRUTH),
            Method("ddim", str(exported_models["gdn"]), SamplerSettings()),
        ),
    )
    entry = _test_objects(cfg)[0]
    upright = evaluate_object(entry, cfg)
    rolled = evaluate_object(entry, dataclasses.replace(cfg, camera_roll_deg=90.0))
    assert [r["method"] for r in rolled] == [GROUND_TRUTH, "ddim"]
    for a, b in zip(upright, rolled, strict=True):
        assert a["success"] == b["success"] and a["collision"] == b["collision"]
        assert abs(a["emd"] - b["emd"]) < 1e-6
    ddim = cfg.methods[1]
    assert rows_key(cfg, ddim) != rows_key(dataclasses.replace(cfg, camera_roll_deg=90.0), ddim)


def test_gdn_eval_command(small_dataset, exported_models, tmp_path):
    out = tmp_path / "cli"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "gdn_cli.main",
            "eval",
            "--model",
            str(exported_models["gdn"]),
            "--data",
            str(small_dataset),
            "--views",
            "1",
            "--grasps",
            "3",
            "--objects-per-category",
            "1",
            "--no-guidance-grid",
            "--rows",
            "headline",
            "--workers",
            "1",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "r.json"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    table = (out / "results.md").read_text()
    assert "GDN DDIM(10) + guidance K=3 M=2" in table
    assert "GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2" in table  # the service's sampler
    assert json.loads((tmp_path / "r.json").read_text())["methods"][0]["method"] == GROUND_TRUTH


def test_the_evaluated_service_row_is_the_services_sampler(exported_models, shipped_model):
    """The rows named after the service's sampler sample as the service does by default, and
    the headline rows are the paper rows of those names (one definition of each)."""
    from gdn_service.pipeline import sampler_settings
    from gdn_service.schemas import GraspRequest
    from gdn_train.evaluate import headline_methods, paper_methods

    gdn = exported_models["gdn"]
    rows = {m.name: m for m in paper_methods(gdn)}
    default = sampler_settings(GraspRequest(points=[[0.0, 0.0, 0.5]] * 64), "gdn", False)
    assert rows["GDN DDIM(10) η=1 α=0.5 + guidance K=3 M=2"].settings == default
    assert default.eta == 1.0 and default.temperature == 0.5
    headline = headline_methods(gdn)
    assert [m.name for m in headline] == [n for n in rows if n in {m.name for m in headline}]
    assert all(rows[m.name] == m for m in headline)
    # a folder with an evaluator: the service's row takes the evaluator's guidance, as a
    # request does that leaves it out
    from gdn_train.evaluate import service_methods

    shipped = service_methods(shipped_model)[-1]
    with_evaluator = sampler_settings(GraspRequest(points=[[0.0, 0.0, 0.5]] * 64), "gdn", True)
    assert shipped.settings == with_evaluator and "evaluator" in shipped.name
    assert service_methods(gdn)[-1].settings == default  # no evaluator there


def test_a_validation_dataset_evaluates_every_object(small_dataset):
    from gdn_train.evaluate import _test_objects

    manifest = json.loads((small_dataset / "manifest.json").read_text())
    every = EvalConfig(data=str(small_dataset), split="all")
    assert len(_test_objects(every)) == len(manifest["objects"])
    test = _test_objects(EvalConfig(data=str(small_dataset)))
    assert {o["split"] for o in test} == {"test"}
    with pytest.raises(ValueError, match="split"):
        EvalConfig(data=str(small_dataset), split="validation")
