"""One pick end to end, as CI's guard of the main job: a real uvicorn server, a real HTTP call
through the SDK, a real PyBullet episode; the outcome comes from the simulation."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from gdn_pick.pick import PickConfig, run_picks
from gdn_pick.scene import PickScene

pytestmark = pytest.mark.slow  # the tiny exported model and whole PyBullet pick episodes


def test_one_pick_through_the_service(exported_models, ready_server, tmp_path):
    with ready_server(exported_models["gdn"]) as srv:
        cfg = PickConfig(categories=("bottle",), poses=1, out=str(tmp_path), gif=False)
        report = run_picks(cfg, srv.url)
    (trial,) = report["trials"]
    assert trial["returned"] > 0 and trial["latency_ms"] > 0
    # the outcome is the executor's, computed from where the object ended
    assert trial["outcome"] in {
        "success",
        "missed",
        "slipped",
        "not_in_box",
        "no_ik",
        "arm_collision",
        "no_grasp",
    }
    assert report["success_rate"] == float(trial["success"])
    assert report["first_try_success_rate"] == float(trial["first_try_success"])
    # closed loop: it tried again after each failure, up to 3 tries, and stopped at a success
    tries = trial["tries"]
    assert 1 <= len(tries) <= 3 and trial["grasps_requested"] == 1000 * len(tries)
    assert all(not t["success"] for t in tries[:-1]) and trial["success"] == tries[-1]["success"]
    assert len({t["request_seed"] for t in tries}) == len(tries)  # a new sample each try
    # attempts are the grasps looked at down each list; the skipped ones are counted by reason
    for t in tries:
        assert t["attempts"] == len(t["looked_at"]) <= t["returned"]
    looked_at = trial["looked_at"]
    assert trial["attempts"] == len(looked_at) == sum(t["attempts"] for t in tries)
    assert trial["skipped"] == {r: looked_at.count(r) for r in ("no_ik", "arm_collision")}
    assert report["skipped_grasps"] == trial["skipped"]
    assert report["mean_attempts"] == trial["attempts"]
    failed = {cause: n for cause, n in report["failures"].items() if n}
    assert failed == ({} if trial["success"] else {trial["outcome"]: 1})
    if trial["png"] is not None:
        with open(trial["png"], "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_gdn_pick_command_prints_the_table(exported_models, tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "gdn_cli.main",
            "pick",
            "--model",
            str(exported_models["gdn"]),
            "--categories",
            "mug",
            "--poses",
            "1",
            "--out",
            str(tmp_path),
            "--json",
            str(tmp_path / "pick.json"),
            "--compare-floating",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "success rate" in result.stdout and "mug_" in result.stdout
    assert "on the first" in result.stdout and "try 1 failed" in result.stdout
    assert "failures by cause" in result.stdout and "floating hand" in result.stdout
    saved = json.loads((tmp_path / "pick.json").read_text())
    assert "success_rate" in saved and len(saved["trials"]) == 1
    assert {"first_try_success_rate", "failures_by_try", "grasps_requested"} <= set(saved)
    assert {"failures", "skipped_grasps", "mean_attempts"} <= set(saved)
    (trial,) = saved["trials"]
    assert {"attempts", "outcome", "latency_ms", "skipped"} <= set(trial)
    # the floating-hand test ran on every returned grasp; the executor on each one it held
    check = trial["floating_check"]
    if trial["returned"]:
        assert len(check["grasps"]) == trial["returned"]
        assert sum(check["floating"].values()) == trial["returned"]
        assert sum(check["executor"].values()) == check["floating_success"]
        assert saved["floating_check"]["floating_success"] == check["floating_success"]


def test_gdn_pick_through_two_sensors_runs_the_same_trials_side_by_side(exported_models, tmp_path):
    """`gdn pick --sensor ideal,d435 --poses 1`: the same trial through each preset (the CI's
    short sensor run), one table of both, every report in the JSON."""
    args = [
        sys.executable, "-m", "gdn_cli.main", "pick", "--model", str(exported_models["gdn"]),
        "--categories", "mug", "--poses", "1", "--tries", "1", "--sensor", "ideal,d435",
        "--out", str(tmp_path), "--json", str(tmp_path / "pick.json"),
    ]  # fmt: skip
    result = subprocess.run(
        args,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "the same trials through each sensor" in result.stdout
    saved = json.loads((tmp_path / "pick.json").read_text())["sensors"]
    assert list(saved) == ["ideal", "d435"]
    (a,), (b,) = saved["ideal"]["trials"], saved["d435"]["trials"]
    assert (a["object_id"], a["pose_seed"]) == (b["object_id"], b["pose_seed"])
    assert (a["tries"][0]["sensor"], b["tries"][0]["sensor"]) == ("ideal", "d435")
    assert (tmp_path / "ideal").is_dir() and (tmp_path / "d435").is_dir()
    bad = subprocess.run(
        [sys.executable, "-m", "gdn_cli.main", "pick", "--sensor", "ideal,ideal"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "distinct" in bad.stderr


def test_a_try_whose_view_lost_the_object_returns_no_grasp(exported_models, ready_server, tmp_path):
    """An object a miss knocked out of the camera's sight: the try asks nothing and ends with
    no grasp and the reason, instead of stopping `gdn pick`; a view the service refuses (a
    422: too few points) ends the same way with the service's reason."""
    import numpy as np

    from gdn_client import GraspClient
    from gdn_pick.pick import _refusable, run_try
    from gdn_sim.objects import default_test_objects

    spec = default_test_objects(("bottle",))["bottle"][0]
    cfg = PickConfig(categories=("bottle",), poses=1, out=str(tmp_path))
    with (
        ready_server(exported_models["gdn"]) as srv,
        GraspClient(srv.url) as client,
        PickScene(spec, seed=0) as scene,
    ):
        T = scene.T_base_object()
        T[:3, 3] += [0.0, 3.0, 0.0]  # far off the table, out of the camera's sight
        scene.set_object_pose(T)
        tried = run_try(client, scene, 0, cfg, tmp_path / "try.png")
        few = np.random.default_rng(0).uniform(-0.02, 0.02, (10, 3)) + np.array([0.0, 0.0, 0.5])
        result, reason = _refusable(lambda: client.grasps(few, np.eye(4), num_grasps=8, top_k=8))
    assert tried["returned"] == 0 and tried["outcome"] == "no_grasp" and not tried["success"]
    assert "out of the camera's sight" in tried["refused"] and tried["points"] == 0
    assert tried["executed_rank"] is None
    assert result is None and "422" in reason and "points" in reason


def test_cleaning_off_turns_the_services_default_stages_off():
    from gdn_pick.pick import request_options
    from gdn_service.schemas import GraspRequest

    body = {"points": [[0.0, 0.0, 0.5]] * 20}
    on = GraspRequest.model_validate({**body, **request_options(PickConfig(num_grasps=100), 0)})
    off = GraspRequest.model_validate(
        {**body, **request_options(PickConfig(num_grasps=100, cleaning=False), 0)}
    )
    assert on.cleaning.table and on.cleaning.detached
    assert not off.cleaning.table and not off.cleaning.detached
    assert off.model_dump(exclude={"cleaning"}) == on.model_dump(exclude={"cleaning"})
