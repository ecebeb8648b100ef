"""`gdn bench --quick` runs end to end (the figures are BENCHMARKS.md's, not a test's)."""

from __future__ import annotations

import json

import pytest

from gdn_eval.bench import MARKDOWN_BEGIN, MARKDOWN_END, benchmarks_markdown, write_outputs

# the tiny exported model; gdn bench starts servers and loads them
pytestmark = pytest.mark.slow


def test_quick_bench_measures_every_figure(exported_models, tmp_path, monkeypatch):
    """Through the command line: --json writes every figure, --markdown '' writes no table."""
    from typer.testing import CliRunner

    from gdn_cli.main import app

    monkeypatch.chdir(tmp_path)  # where a default BENCHMARKS.md would land
    out = tmp_path / "bench.json"
    args = ["bench", "--quick", "--model", str(exported_models["gdn"]), "--json", str(out)]
    invoked = CliRunner().invoke(app, [*args, "--markdown", ""])
    assert invoked.exit_code == 0, invoked.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench.json"]
    result = json.loads(out.read_text())
    p50 = result["ddim10_guided"]["p50"]
    for key in ("ddim10_guided", "ddpm100_guided", "torch_reference_sampling"):
        assert result[key]["p50"] > 0 and result[key]["p99"] >= result[key]["p50"]
    assert result["throughput_2_workers"]["errors"] == 0
    assert result["throughput_2_workers"]["ok"] > 0
    assert len(result["rss_mb_2_workers"]) == 2  # one per worker, helpers excluded
    assert all(50 < mb < 2000 for mb in result["rss_mb_2_workers"])
    assert set(result["stages_ms"]) >= {"encode", "denoise", "guidance", "filter", "total"}
    assert result["cloud_field"] == "points_b64" and result["ddim10_guided_points_lists"]["p50"] > 0
    assert set(result["throughput_by_clients"]) == {"1", "8"}
    for table in ("by_num_grasps", "by_points"):  # each scaling row: latency and its stages
        for row in result[table].values():
            assert row["p50"] > 0 and set(row["stages_ms"]) >= {"denoise", "guidance", "total"}
    assert all(t["ok"] > 0 for t in result["throughput_by_clients"].values())
    # the model-only floor: the request's own ONNX calls, replayed alone (a part of the request)
    from gdn_core import defaults

    steps = json.loads((exported_models["gdn"] / "metadata.json").read_text())["diffusion"]
    for key, calls in (("model_floor", 10), ("model_floor_ddpm100", steps["num_steps"])):
        sessions = result[key]["sessions"]
        assert sessions["encoder"]["calls"] == 1
        assert sessions["generator"]["calls"] == calls + defaults.GUIDANCE_EXTRA_STEPS
        assert result[key]["total_ms"] > 0
    assert 0 < result["model_floor"]["total_ms"] < p50
    assert result["floor_ratios"]["p50"] == pytest.approx(p50 / result["model_floor"]["total_ms"])
    text = benchmarks_markdown(result)
    assert "| speed-up vs the reference |" in text and result["date"] in text
    assert "| p50 ÷ floor |" in text

    # --baseline: an earlier run's figures beside this one's; BENCHMARKS.md keeps the sections
    # around its generated part
    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\nold table\n\n## Levers, by hand\n\nkept\n")
    earlier = {**result, "ddim10_guided": {**result["ddim10_guided"], "p50": 2 * p50}}
    write_outputs(result, None, md, before=earlier)
    first = md.read_text()
    assert first.endswith("old table\n\n## Levers, by hand\n\nkept\n")
    assert first.count(MARKDOWN_BEGIN) == 1 and first.count(MARKDOWN_END) == 1
    assert f"| {2 * p50:.0f} ms | {p50:.0f} ms | {-p50:+.1f} (-50%) |" in first
    write_outputs(result, None, md)  # again: the generated part is replaced, the rest kept
    second = md.read_text()
    assert second.count(MARKDOWN_BEGIN) == 1 and "| before | after |" not in second
    assert second.split(MARKDOWN_END, 1)[1] == first.split(MARKDOWN_END, 1)[1]


def test_a_baseline_that_is_no_bench_result_is_refused_before_the_run(tmp_path):
    from typer.testing import CliRunner

    from gdn_cli.main import app

    bad = tmp_path / "before.json"
    bad.write_text('{"p50": 3}')
    invoked = CliRunner().invoke(app, ["bench", "--baseline", str(bad), "--markdown", ""])
    assert invoked.exit_code == 2
    assert "--baseline" in invoked.output and "is not a `gdn bench --json` result" in invoked.output
