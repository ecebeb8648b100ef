"""One pick end to end, as CI's guard of the main job: a real uvicorn server, a real HTTP call
through the SDK, a real PyBullet episode; the outcome comes from the simulation."""

from __future__ import annotations

import json
import subprocess
import sys

from gdn_client.pick import PickConfig, run_picks


def test_one_pick_through_the_service(exported_models, start_server, tmp_path):
    srv = start_server(exported_models["gdn"])
    try:
        srv.wait_listening()
        srv.wait_ready()
        cfg = PickConfig(categories=("bottle",), poses=1, out=str(tmp_path), gif=False)
        report = run_picks(cfg, srv.url)
    finally:
        srv.stop()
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
    if trial["png"] is not None:
        with open(trial["png"], "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_gdn_pick_command_prints_the_table(exported_models, tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "gdn_core.cli",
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
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "success rate" in result.stdout and "mug_" in result.stdout
    saved = json.loads((tmp_path / "pick.json").read_text())
    assert "success_rate" in saved and len(saved["trials"]) == 1
