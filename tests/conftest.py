"""Session fixtures shared by the test packages: the --small dataset and tiny trained models.

The dataset is generated into a temporary folder (~2 min on 2 cores), except that a complete
`artifacts/data/small` of the same configuration is copied instead (a fresh clone has none).
Training and export are the expensive steps of the train, export and service tests, so each
model kind is trained once (a few steps of configs/ci.toml) and exported once per session.
Heavy imports (torch, pybullet, trimesh) stay inside the fixtures: collecting the core tests
must not need them.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
CI_CONFIG = REPO / "configs" / "ci.toml"
KINDS = ("gdn", "euclidean", "cvae")
TINY_STEPS = 12


def _reusable_small_dataset(config_dict: dict[str, Any]) -> Path | None:
    """artifacts/data/small when its manifest was written by the current --small preset."""
    root = REPO / "artifacts" / "data" / "small"
    manifest = root / "manifest.json"
    if not manifest.is_file():
        return None
    if json.loads(manifest.read_text())["config"] != json.loads(json.dumps(config_dict)):
        return None
    return root


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> Path:
    """A complete --small dataset (22 objects, 2 views each) in a session temp folder."""
    from gdn_data import generate
    from gdn_data.loader import shard_paths

    config = generate.PRESETS["small"]
    root = tmp_path_factory.mktemp("data") / "small"
    existing = _reusable_small_dataset(config.to_dict())
    if existing is not None:
        # a copy: a concurrent `gdn data generate --small` may still be writing the original
        shutil.copytree(existing, root, ignore=shutil.ignore_patterns(".*"))
    num_objects = 2 * 11  # two per category and two random objects
    missing = existing is None or len(shard_paths(root)) < num_objects
    # generate_dataset resumes: it only builds the shards the copy lacks
    generate.generate_dataset(config, root, workers=2 if missing else 1)
    assert len(shard_paths(root)) == num_objects
    return root


def tiny_config(data: Path, out: Path, kind: str = "gdn", **train: Any):
    """configs/ci.toml with data and out replaced, one torch thread, and the given overrides.

    One thread: on a shared 2-core machine torch's default of 2 threads made a training step
    ~50× slower (0.03 s → 1.4 s) while another process kept both cores busy.
    """
    from gdn_train.config import load_config

    cfg = load_config(CI_CONFIG)
    return dataclasses.replace(
        cfg,
        model=dataclasses.replace(cfg.model, kind=kind),
        train=dataclasses.replace(
            cfg.train, data=str(data), out=str(out), threads=1, **train
        ),
    )


@pytest.fixture(scope="session")
def tiny_runs(small_dataset, tmp_path_factory) -> dict[str, Path]:
    """kind → run folder of a 12-step training run of each model kind."""
    from gdn_train.train import train

    base = tmp_path_factory.mktemp("runs")
    runs = {}
    for kind in KINDS:
        cfg = tiny_config(
            small_dataset,
            base / kind,
            kind,
            steps=TINY_STEPS,
            checkpoint_every=6,
            log_every=3,
        )
        runs[kind] = train(cfg, "cpu", progress=False)
    return runs


@pytest.fixture(scope="session")
def exported_models(tiny_runs, small_dataset, tmp_path_factory) -> dict[str, Path]:
    """kind → folder of the ONNX export of that kind's tiny run."""
    from gdn_train.export import dataset_record, export_model

    base = tmp_path_factory.mktemp("models")
    record = dataset_record(small_dataset)
    models = {}
    for kind, run in tiny_runs.items():
        models[kind] = base / kind
        export_model(run, models[kind], record)
    return models
