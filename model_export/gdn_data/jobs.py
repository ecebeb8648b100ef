"""Per-object jobs of `gdn data generate` and `gdn data evaluator`: on this machine's worker
processes, or as Ray tasks (the `ray` extra; the cluster RAY_ADDRESS names, else a local Ray).

Each job writes its own shard and seeds itself from its object, so the backend and the worker
count do not change what is written; only where and in what order the jobs run.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm

BACKENDS = ("local", "ray")


def check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")


def run_jobs(
    worker: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int | None = None,
    desc: str = "objects",
    backend: str = "local",
    progress: bool = True,
) -> None:
    """worker(job) for every job, with a progress bar (unit "obj") as they finish; what a job
    raises is raised here. `worker` must be a module-level function (the jobs are pickled).

    backend "local": in this process when workers is 1, else in `workers` spawned processes
    (None: one per core); "ray": one Ray task (one CPU) each, a local Ray of `workers` CPUs
    without RAY_ADDRESS. On a cluster every path a job names must be one every node can reach
    (a shared file system)."""
    check_backend(backend)
    workers = workers or os.cpu_count() or 1
    if backend == "ray":
        _run_on_ray(worker, jobs, workers, desc, progress)
    elif workers == 1:
        for job in tqdm(jobs, desc=desc, unit="obj", disable=not progress):
            worker(job)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for _ in tqdm(
                pool.imap_unordered(worker, jobs),
                total=len(jobs),
                desc=desc,
                unit="obj",
                disable=not progress,
            ):
                pass


def _run_on_ray(
    worker: Callable[[Any], Any], jobs: Sequence[Any], workers: int, desc: str, progress: bool
) -> None:
    try:
        import ray
    except ImportError as missing:
        raise RuntimeError("--backend ray needs Ray: pip install 'gdn-grasp[ray]'") from missing
    address = os.environ.get("RAY_ADDRESS")
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
        )
    try:
        task = ray.remote(num_cpus=1)(worker)
        pending = [task.remote(job) for job in jobs]
        with tqdm(total=len(pending), desc=desc, unit="obj", disable=not progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                ray.get(done)  # a failed object raises here
                bar.update(len(done))
    finally:
        if started:
            ray.shutdown()
