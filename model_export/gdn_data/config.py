"""What determines a dataset: `DatasetConfig` (stored in its manifest and hashed), the table
scenes' `TableSceneParams`, and the named presets of `gdn data generate --preset`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from gdn_core import gripper
from gdn_data.candidates import CandidateParams
from gdn_sim import objects, physics


@dataclass(frozen=True)
class TableSceneParams:
    """What a table-scene object holds (recorded in the dataset manifest)."""

    rests_per_object: int = 2
    views_per_rest: int = 4
    floating_views: int = 2
    distance: tuple[float, float] = (0.4, 1.0)
    elevation_deg: tuple[float, float] = (20.0, 75.0)
    fov_deg: tuple[float, float] = (45.0, 60.0)
    look_at_jitter: float = 0.02
    table_points: int = 256
    near_table_candidates: int = 100  # per rest, before the penetration test
    pad_height: tuple[float, float] = (0.0005, 0.003)
    max_tilt_deg: float = 15.0

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT_ROOT = Path("artifacts/data")


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines a dataset; stored in its manifest and hashed."""

    name: str = "default"
    seed: int = objects.DEFAULT_CATALOGUE_SEED
    per_category: int = objects.DEFAULT_PER_CATEGORY
    n_random: int = 200
    test_fraction: float = objects.DEFAULT_TEST_FRACTION
    views_per_object: int = 8
    image_size: int = 400
    num_points: int = 1024  # preprocessed points stored per view (the model's input size)
    candidates: CandidateParams = field(default_factory=CandidateParams)
    protocol: physics.ProtocolParams = field(default_factory=physics.ProtocolParams)
    # where the catalogue starts (`objects.build_object_catalogue`): the validation preset's
    # objects come after the default's
    first_index: int = 0
    first_random: int = 0
    # table-top scenes (`gdn_data.table_scenes`): resting poses, near-table grasps, labels with
    # the table present and views from a robot's cameras; None: floating objects only
    table: TableSceneParams | None = None
    # the procedural categories (`objects.build_object_catalogue`): None, CAT10's; the novel
    # presets name `objects.NOVEL_CATEGORIES`
    categories: tuple[str, ...] | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        # added after the default dataset was hashed: recorded only when set, so the manifests
        # (and hashes) of datasets that start at 0 (or have no table, or CAT10's categories)
        # are what they were
        for name in ("first_index", "first_random"):
            if d[name] == 0:
                del d[name]
        for name in ("table", "categories"):
            if d[name] is None:
                del d[name]
        d["gripper_version"] = gripper.GRIPPER_VERSION
        return d

    def catalogue(self) -> list[objects.ObjectSpec]:
        """This configuration's objects."""
        return objects.build_object_catalogue(
            self.per_category,
            self.n_random,
            self.seed,
            self.first_index,
            self.first_random,
            objects.CATEGORIES if self.categories is None else self.categories,
        )


PRESETS: dict[str, DatasetConfig] = {
    "default": DatasetConfig(),
    # CI's dataset: two objects per category (one train, one test), few candidates and views.
    "small": DatasetConfig(
        name="small",
        per_category=2,
        n_random=2,
        test_fraction=0.5,
        views_per_object=2,
        image_size=200,
        candidates=CandidateParams(num_candidates=80),
    ),
    # Tuning sampler settings (`gdn eval --data artifacts/data/val --split all`): 3 new objects
    # per procedural category and 6 random_urdfs meshes, none of them in the default dataset
    # (train or test), generated and labelled like it.
    "val": DatasetConfig(name="val", per_category=3, n_random=6, first_index=40, first_random=200),
    # Table-top scenes of the default catalogue (same objects, same split): per object its
    # floating views and 2 resting poses × 4 robot-camera views, 300 antipodal candidates and up
    # to 100 near-table ones per rest. `--max-objects` makes a balanced part of it.
    "table": DatasetConfig(
        name="table",
        candidates=CandidateParams(num_candidates=300),
        table=TableSceneParams(),
    ),
    # Tuning sampler settings on table scenes (`gdn eval --data artifacts/data/table-val --split
    # all --scenes table`): the val preset's objects (none in the default or table datasets)
    # resting on a table, labelled like the table preset with fewer candidates (the set
    # measures the generator's own grasps, labelled afresh by the physics test).
    "table-val": DatasetConfig(
        name="table-val",
        per_category=3,
        n_random=6,
        first_index=40,
        first_random=200,
        candidates=CandidateParams(num_candidates=120),
        table=TableSceneParams(near_table_candidates=60),
    ),
    # CI's table scenes: the small preset's objects, one rest, few candidates and views.
    "table-small": DatasetConfig(
        name="table-small",
        per_category=2,
        n_random=2,
        test_fraction=0.5,
        image_size=200,
        candidates=CandidateParams(num_candidates=60),
        table=TableSceneParams(
            rests_per_object=1, views_per_rest=2, floating_views=1, near_table_candidates=40
        ),
    ),
    # Table scenes of the six novel procedural families (`objects.NOVEL_CATEGORIES`: superquadric,
    # csg, kettle, prism, bin, toy; no random_urdfs), 12 objects each, labelled like the table
    # preset. Its test split (4 of 12 per family) is the held-out validation set for shapes
    # outside CAT10: `gdn eval --data artifacts/data/novel-table`.
    "novel-table": DatasetConfig(
        name="novel-table",
        per_category=12,
        n_random=0,
        test_fraction=0.34,
        # fewer candidates than the table preset's 300 + 100: the set measures rankings of the
        # generator's own grasps (labelled afresh by `gdn data evaluator`), and its objects'
        # many convex pieces make each physics test slower
        candidates=CandidateParams(num_candidates=120),
        table=TableSceneParams(near_table_candidates=60),
        categories=objects.NOVEL_CATEGORIES,
    ),
    # 12 more per family after novel-table's (none shared), split the same way: more training
    # objects of the new families for the evaluator, and 24 more held-out ones
    "novel-table-extra": DatasetConfig(
        name="novel-table-extra",
        per_category=12,
        n_random=0,
        first_index=12,
        test_fraction=0.34,
        candidates=CandidateParams(num_candidates=120),
        table=TableSceneParams(near_table_candidates=60),
        categories=objects.NOVEL_CATEGORIES,
    ),
    # CI's novel table scenes: two objects per family (one train, one test), as table-small.
    "novel-table-small": DatasetConfig(
        name="novel-table-small",
        per_category=2,
        n_random=0,
        test_fraction=0.5,
        image_size=200,
        candidates=CandidateParams(num_candidates=60),
        table=TableSceneParams(
            rests_per_object=1, views_per_rest=2, floating_views=1, near_table_candidates=40
        ),
        categories=objects.NOVEL_CATEGORIES,
    ),
    # More training objects (`train.extra_data`): 40 per procedural category and 400 random_urdfs
    # meshes after the default's and the validation preset's. 500 candidates each, not 1000:
    # the model is short of objects, not of grasps per object (its held-out loss stayed flat over
    # two cycles on the default's 510), and half the candidates halve an object's cost (physics
    # and candidate sampling are ~97 % of it): about 1.8 h on 2 cores instead of 3.5.
    "extra": DatasetConfig(
        name="extra",
        per_category=40,
        n_random=400,
        first_index=43,
        first_random=206,
        candidates=CandidateParams(num_candidates=500),
    ),
}
