"""`gdn_data.jobs.run_jobs`: every job runs once, in this process or in worker processes, and a
job's error reaches the caller (the per-object runner of `gdn data generate` and `evaluator`)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gdn_data.jobs import run_jobs


def _touch(job: tuple[Path, str]) -> int:
    """A job: write <folder>/<name> with the pid that ran it."""
    folder, name = job
    (folder / name).write_text(str(os.getpid()))
    return os.getpid()


def _fail(job: str) -> None:
    raise RuntimeError(f"job {job} failed")


@pytest.mark.parametrize("workers", [1, 2])
def test_every_job_runs_once(tmp_path, workers):
    names = [f"obj_{k}" for k in range(5)]
    run_jobs(_touch, [(tmp_path, n) for n in names], workers, "test", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == names
    pids = {int((tmp_path / n).read_text()) for n in names}
    # one worker runs them here; more run them in processes of their own
    assert (pids == {os.getpid()}) if workers == 1 else (os.getpid() not in pids)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_job_raises(workers):
    with pytest.raises(RuntimeError, match="job b failed"):
        run_jobs(_fail, ["b"], workers, progress=False)


def test_no_jobs_and_an_unknown_backend(tmp_path):
    run_jobs(_touch, [], 2, progress=False)
    with pytest.raises(ValueError, match="backend must be one of"):
        run_jobs(_touch, [(tmp_path, "x")], 1, backend="dask")
    assert not any(tmp_path.iterdir())
