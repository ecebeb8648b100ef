"""Training configuration: `gdn train CONFIG` reads a TOML file into these dataclasses.

A config file has a `[model]` and a `[train]` table; keys left out take the defaults below, and
unknown keys are an error (a typo must not silently train the default). `configs/` holds the
shipped model's config and the baselines'.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from gdn_core.pointnet_groups import GroupingLevel
from gdn_data.evaluator_data import SOURCES

MODEL_KINDS = ("gdn", "euclidean", "cvae")


@dataclass(frozen=True)
class ModelConfig:
    """Network sizes and the input conventions the exported model records in its metadata."""

    kind: str = "gdn"  # gdn | euclidean | cvae
    num_points: int = 1024
    # How the model knows the table: 0, from the views alone; K > 0, the last K of the
    # num_points input points are the table plane's (`gdn_core.table.cloud_with_table`; the
    # object's first num_points − K when there is no table).
    table_points: int = 0
    # Model-frame metres per normalised unit, for points and translations alike: hand origins
    # lie within ~0.3 m of the cloud's mean (objects ≤ 36 cm, the hand 0.105 m behind the grasp).
    translation_scale: float = 0.3
    # PointNet++ levels: (centroids, radius in metres, neighbours) and their shared MLPs.
    # Smaller than the paper's encoder (6-DOF GraspNet's: 512 and 128 centroids of 64 neighbours,
    # MLPs up to 1024 wide) to fit the 2-core CPU budget: 0.14 s forward + backward for 32
    # clouds against 0.71 s for 256 × 32 / 64 × 32 centroids (measured on this machine).
    sa1: tuple[int, float, int] = (128, 0.025, 16)
    sa1_mlp: tuple[int, ...] = (32, 32, 64)
    sa2: tuple[int, float, int] = (32, 0.06, 16)
    sa2_mlp: tuple[int, ...] = (64, 64, 128)
    global_mlp: tuple[int, ...] = (128, 256)
    point_dim: int = 256  # z_p and the context c
    step_dim: int = 64  # sinusoidal z_i
    hidden: int = 256  # z_G
    num_blocks: int = 4
    num_diffusion_steps: int = 100
    latent_dim: int = 4  # CVAE only
    kl_weight: float = 1e-2  # CVAE only

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"model.kind must be one of {MODEL_KINDS}, got {self.kind!r}")
        if not 0 <= self.table_points <= self.num_points // 2:
            raise ValueError(
                f"model.table_points must be in [0, num_points / 2], got {self.table_points}"
            )
        self.grouping_levels()  # validates the levels

    @property
    def object_points(self) -> int:
        """The object's share of the input cloud."""
        return self.num_points - self.table_points

    def grouping_levels(self) -> list[GroupingLevel]:
        return [GroupingLevel(int(c), float(r), int(k)) for c, r, k in (self.sa1, self.sa2)]


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation: the paper's Adam 3e-4 on 32 objects × 32 grasps, plus an EMA."""

    data: str = "artifacts/data/default"
    # More training data: every object of these datasets trains too (their own split is
    # ignored); none may share an object with `data` (`gdn data generate --preset extra`).
    extra_data: tuple[str, ...] = ()
    # Which of the extra datasets' objects train: None, all of them (the `extra` preset's
    # objects are all new to the model); "train", only their training split, so that a preset
    # whose test split is a held-out set (novel-table, novel-table-extra) keeps it held out.
    extra_data_split: str | None = None
    out: str = "artifacts/runs/gdn"
    seed: int = 0
    steps: int = 20000
    max_minutes: float | None = None  # stop (and checkpoint) after this much wall time
    objects_per_batch: int = 32
    grasps_per_object: int = 32
    learning_rate: float = 3e-4
    # From this step on the learning rate falls linearly, to 0 after the last step (None: constant).
    lr_decay_start: int | None = None
    ema_decay: float = 0.999
    checkpoint_every: int = 500
    log_every: int = 50
    threads: int | None = None  # torch CPU threads (None: torch's default)
    # A run's checkpoint.pt, or an exported model folder (its torch_state.pt: the EMA weights),
    # whose weights (and EMA) start this run, with a fresh optimiser and this config's schedule
    # from step 0: another cycle of training (the same model and `data`; extra_data may differ).
    init_from: str | None = None
    # Turn each training view by a uniform random angle about the camera's optical axis, points
    # and grasps together (`gdn_data.loader`): more views of each object for free.
    roll_augmentation: bool = False
    # Table-scene data (`gdn data generate --preset table`): the share of a batch's objects seen
    # floating (their rest 0), the rest on the table; None: every view alike (1 in 5 floating).
    floating_share: float | None = None
    # Sensor copies of `data` (`gdn data sensor-views`: its views through a real camera and
    # segmenter, then the service's cleaning): with probability sensor_share an object of a
    # batch is seen through one of them (chosen uniformly) instead of its rendered views.
    sensor_data: tuple[str, ...] = ()
    sensor_share: float = 0.0
    # On-policy fine-tuning (issue 32, lever 2): the evaluator's data of train.data
    # (`gdn data evaluator`: a generator's own grasps on its views, labelled by the physics
    # test); the successes of `onpolicy_sources` join each training object's grasps, labelled
    # for every rest as the dataset labels its own (`gdn_train.records.with_generator_successes`).
    onpolicy_data: tuple[str, ...] = ()
    onpolicy_sources: tuple[str, ...] = ("guided", "diverse")

    def __post_init__(self) -> None:
        if not 0.0 <= self.sensor_share <= 1.0:
            raise ValueError(f"train.sensor_share must lie in [0, 1], got {self.sensor_share}")
        if self.sensor_share > 0.0 and not self.sensor_data:
            raise ValueError(
                "train.sensor_share > 0 needs train.sensor_data (gdn data sensor-views)"
            )
        if unknown := sorted(set(self.onpolicy_sources) - set(SOURCES)):
            raise ValueError(
                f"train.onpolicy_sources: {unknown} not among the evaluator data's {SOURCES}"
            )
        if self.onpolicy_data and not self.onpolicy_sources:
            raise ValueError("train.onpolicy_data needs at least one of train.onpolicy_sources")
        if self.extra_data_split not in (None, "train"):
            raise ValueError(
                f'train.extra_data_split must be "train" or absent, got {self.extra_data_split!r}'
            )
        if self.floating_share is not None and not 0.0 <= self.floating_share <= 1.0:
            raise ValueError(f"train.floating_share must lie in [0, 1], got {self.floating_share}")
        if self.lr_decay_start is not None and not 0 <= self.lr_decay_start < self.steps:
            raise ValueError(
                f"train.lr_decay_start must lie in [0, steps = {self.steps}), "
                f"got {self.lr_decay_start}"
            )

    def learning_rate_at(self, step: int) -> float:
        """The learning rate of the update after `step` updates (0 ≤ step < steps)."""
        start = self.lr_decay_start
        if start is None or step < start:
            return self.learning_rate
        return self.learning_rate * (self.steps - step) / (self.steps - start)


@dataclass(frozen=True)
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ValueError(f"unknown key(s) in [{where}]: {', '.join(unknown)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    return cls(**values)


def config_from_dict(data: dict[str, Any]) -> Config:
    unknown = sorted(set(data) - {"model", "train"})
    if unknown:
        raise ValueError(f"unknown table(s): {', '.join(unknown)}; expected [model] and [train]")
    return Config(
        model=_build(ModelConfig, data.get("model", {}), "model"),
        train=_build(TrainConfig, data.get("train", {}), "train"),
    )


def load_config(path: Path | str) -> Config:
    """Read a TOML config (see the module docstring)."""
    with open(path, "rb") as f:
        return config_from_dict(tomllib.load(f))
