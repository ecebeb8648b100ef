"""`gdn rank-check --refine`: the summary's figures from per-view records, and (slow: PyBullet)
a run on the table-small dataset's held-out objects through the service's own selection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gdn_eval.refine_check import RefineCheckConfig, run_refine_check, summarise


def _view(name: str, base: list[int], refined: list[int], in_place: list[int]) -> dict:
    moved = np.array([1, 0] + [0] * (len(refined) - 2), bool)
    return {
        "set": name,
        "object_id": f"{name}-{len(base)}",
        "view": 0,
        "by_steps": {
            0: {
                "ranked": 12, "refined": 0, "success": np.array(base, bool),
                "predicted": np.linspace(0.9, 0.5, len(base)), "moved": np.zeros(len(base), bool),
                "success_unrefined": np.zeros(0, bool), "predicted_unrefined": np.zeros(0),
                "success_in_place": np.array(base, bool), "select_s": 0.1, "refine_s": 0.0,
            },
            1: {
                "ranked": 12, "refined": 6, "success": np.array(refined, bool),
                "predicted": np.linspace(0.95, 0.6, len(refined)), "moved": moved,
                "success_unrefined": np.array([0], bool), "predicted_unrefined": np.array([0.7]),
                "success_in_place": np.array(in_place, bool), "select_s": 0.2, "refine_s": 0.1,
            },
        },
    }  # fmt: skip


def test_the_summary_pairs_each_view_with_its_unrefined_self():
    views = [
        _view("a", [1, 0, 1, 1], [0, 1, 1, 1], [1, 1, 1, 1]),
        _view("a", [0, 0, 1, 1], [1, 0, 1, 1], [0, 0, 1, 1]),
    ]
    rows = {(r["set"], r["refine_steps"]): r for r in summarise(views, (0, 1))}
    assert set(rows) == {("a", 0), ("a", 1), ("all", 0), ("all", 1)}
    base, refined = rows[("a", 0)], rows[("a", 1)]
    assert base["views"] == 2 and base["top1"] == 0.5 and refined["top1"] == 0.5
    assert base["top10"] == np.mean([0.75, 0.5]) and refined["top10"] == np.mean([0.75, 0.75])
    assert refined["top1_change"] == 0.0 and refined["top10_change"] == 0.125
    assert refined["top1_change_se"] == pytest.approx(np.std([-1, 1], ddof=1) / np.sqrt(2))
    # the moved grasp (the first of each refined top-10): 0 unrefined, 0 then 1 refined
    assert refined["moved_top10_grasps"] == 2 and refined["moved_success_before"] == 0.0
    assert refined["moved_success_after"] == 0.5 and refined["moved_success_change"] == 0.5
    assert refined["top1_in_place"] == 0.5 and refined["top10_in_place_change"] == 0.125
    assert refined["moved_share"] == 0.5 and refined["refine_ms"] == pytest.approx(100.0)


def test_the_baseline_must_be_among_the_settings():
    with pytest.raises(ValueError, match="hold 0"):
        RefineCheckConfig(steps=(1, 3))


@pytest.mark.slow  # PyBullet on the table-small dataset's held-out objects
def test_a_run_refines_the_services_grasps_and_labels_them(table_small_dataset, shipped_model):
    cfg = RefineCheckConfig(
        model=str(shipped_model),
        data=(str(table_small_dataset),),
        objects=2,
        views=1,
        grasps=30,
        steps=(0, 1),
        latency_rounds=2,
    )
    report = run_refine_check(cfg, progress=False)
    json.dumps(report)  # the report is JSON as it stands
    assert report["views"], "no held-out view on the table"
    for view in report["views"]:
        base, refined = view["by_steps"]["0"], view["by_steps"]["1"]
        assert base["ranked"] == refined["ranked"] > 0  # the same samples and filters
        assert len(base["success"]) == min(10, base["ranked"]) == len(refined["success"])
        # the refinement moved ranked grasps; those of the top-10 are among them (a top grasp
        # the evaluator already rates near 1 has no slope to climb and may stay in place)
        assert refined["refined"] > 0 and sum(refined["moved"]) <= refined["refined"]
        # every score of the refined top-10 is at least the unrefined one of the same rank
        assert all(
            a >= b - 1e-5 for a, b in zip(refined["predicted"], base["predicted"], strict=True)
        )
        # a grasp left in place keeps its sample's label
        for j, moved, ok in zip(
            refined["index"], refined["moved"], refined["success"], strict=True
        ):
            if not moved and j in base["index"]:
                assert ok == base["success"][base["index"].index(j)]
    rows = {(r["set"], r["refine_steps"]) for r in report["rows"]}
    assert ("all", 0) in rows and ("all", 1) in rows
    latency = {r["refine_steps"]: r for r in report["latency"]["rows"]}
    assert latency[0]["refine_ms_median"] == 0.0 < latency[1]["refine_ms_median"]
