"""`gdn bench --quick` runs end to end (the figures are BENCHMARKS.md's, not a test's)."""

from __future__ import annotations

import json

import pytest

from gdn_train.bench import benchmarks_markdown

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
    for key in ("ddim10_guided", "ddpm100_guided", "torch_reference_sampling"):
        assert result[key]["p50"] > 0 and result[key]["p99"] >= result[key]["p50"]
    assert result["throughput_2_workers"]["errors"] == 0
    assert result["throughput_2_workers"]["ok"] > 0
    assert len(result["rss_mb_2_workers"]) == 2  # one per worker, helpers excluded
    assert all(50 < mb < 2000 for mb in result["rss_mb_2_workers"])
    assert set(result["stages_ms"]) >= {"encode", "denoise", "guidance", "filter", "total"}
    text = benchmarks_markdown(result)
    assert "| speed-up vs the reference |" in text and result["date"] in text
