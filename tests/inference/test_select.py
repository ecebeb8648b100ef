"""The stage boundaries of gdn_inference.select on the shipped model (models/gdn-default) and the
committed mug view of tests/fixtures/golden_pipeline.npz: what `filter_and_rank` returns (order,
ties, `keep`, the collision count) and how `select_grasps` composes the frames and the two filters.

Each expectation is rebuilt from the stages themselves (sample_grasps, the filters, the score),
called on their own, so a wrong index, frame or count in the wiring fails here. onnxruntime only:
no torch, no pybullet.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from gdn_core import frames, gripper, guidance
from gdn_core.table import TablePlane
from gdn_inference import filters, ranking
from gdn_inference.cleaning import CleaningSettings
from gdn_inference.model import GraspModel
from gdn_inference.sampling import ModelView, SamplerSettings, sample_grasps
from gdn_inference.select import (
    Observation,
    Selection,
    SelectionSettings,
    TableFilter,
    filter_and_rank,
    select_grasps,
)
from gdn_service.settings import DEFAULT_MODEL_DIR

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_pipeline.npz"
NUM_GRASPS = 64
SEED = 3
SAMPLER = SamplerSettings()  # unguided DDIM(10): many grasps collide with the cloud


@dataclass(frozen=True)
class Stages:
    """The pipeline's stages run one by one for the golden view and SEED."""

    points_camera: np.ndarray  # (P, 3) the raw view
    T_base_camera: np.ndarray
    points_model: np.ndarray  # (1024, 3) preprocessed, in the model frame
    T_camera_model: np.ndarray
    T_model_hand: np.ndarray  # (NUM_GRASPS, 4, 4)


@pytest.fixture(scope="module")
def model() -> GraspModel:
    return GraspModel(DEFAULT_MODEL_DIR)


@pytest.fixture(scope="module")
def stages(model) -> Stages:
    with np.load(GOLDEN) as z:
        points_camera = z["points_camera"].astype(np.float64)
        T_base_camera = z["T_base_camera"]
    cloud = model.preprocess(points_camera)
    points_model, T_camera_model = frames.points_camera_to_model(cloud, T_base_camera)
    view = ModelView.encode(model, points_model)
    T_model_hand = sample_grasps(
        model, view, NUM_GRASPS, SAMPLER, np.random.default_rng(SEED)
    ).T_model_hand
    return Stages(points_camera, T_base_camera, points_model, T_camera_model, T_model_hand)


def _select(
    model: GraspModel,
    stages: Stages,
    table: TableFilter | None,
    seed: int = SEED,
    ranking_by: str | None = "heuristic",
) -> Selection:
    """select_grasps on the stages' cloud; ranked by the heuristic (what `filter_and_rank`
    ranks by without an evaluator) unless ranking_by says otherwise (None: the default)."""
    settings = SelectionSettings(
        NUM_GRASPS,
        SAMPLER,
        table=table,
        # the table's band off: these tests place tables through the cloud to test the filter
        cleaning=CleaningSettings(table_band=None),
        ranking=ranking_by,
    )
    observation = Observation(stages.points_camera, stages.T_base_camera)
    return select_grasps(model, observation, settings, np.random.default_rng(seed))


def _lowest_z(T_base_hand: np.ndarray) -> np.ndarray:
    """(n,) the lowest base-frame z of each open gripper's collision hulls."""
    return gripper.hull_vertices(T_base_hand, gripper.OPEN_WIDTH)[..., 2].min(axis=-1)


# ---------------------------------------------------------------- filter_and_rank


def test_survivors_come_best_first_each_with_its_own_score(stages):
    T, cloud = stages.T_model_hand, stages.points_model
    order, scores, rejected = filter_and_rank(T, cloud)
    clear = filters.clear_of_cloud(T, cloud)
    assert 0 < rejected < NUM_GRASPS  # both verdicts occur: the checks below mean something
    assert rejected == int((~clear).sum())
    assert sorted(order.tolist()) == np.flatnonzero(clear).tolist()  # each survivor, once
    assert np.all(np.diff(scores) <= 0)
    # every score belongs to the grasp it is listed with (scored alone, in the model frame)
    alone = [ranking.score_grasps(T[i : i + 1], cloud)[0] for i in order]
    np.testing.assert_allclose(scores, alone, rtol=1e-12, atol=1e-12)


def test_ties_keep_the_sampling_order(stages):
    """Every grasp twice (i and i + n): each pair ties, and the first copy comes first."""
    n = NUM_GRASPS
    T = np.concatenate([stages.T_model_hand, stages.T_model_hand])
    order, scores, rejected = filter_and_rank(T, stages.points_model)
    survivors = len(order) // 2
    assert survivors > 1 and len(order) == 2 * survivors and rejected % 2 == 0
    tied = scores[:-1] == scores[1:]
    assert tied.sum() >= survivors  # at least the pairs
    assert np.all(order[:-1][tied] < order[1:][tied]), "equal scores out of sampling order"
    # the pairs' order is the single copies' order
    single, single_scores, _ = filter_and_rank(stages.T_model_hand, stages.points_model)
    first = [i for i in order if i < n]
    assert first == single.tolist()
    # a run of equal scores in the single ranking (a pair, or distinct grasps that tie too):
    # its first copies in sampling order, then its second copies
    runs = np.split(single, np.flatnonzero(np.diff(single_scores) != 0) + 1)
    assert order.tolist() == [i for run in runs for i in (*run, *(run + n))]


def test_keep_excludes_grasps_and_counts_only_its_own_collisions(stages):
    T, cloud = stages.T_model_hand, stages.points_model
    everyone, _, rejected_all = filter_and_rank(T, cloud)
    clear = filters.clear_of_cloud(T, cloud)
    keep = np.random.default_rng(0).random(NUM_GRASPS) < 0.6
    keep[everyone[0]] = False  # the best grasp is out of the running
    order, scores, rejected = filter_and_rank(T, cloud, keep)
    assert keep.sum() < NUM_GRASPS and (~clear & ~keep).any()
    assert not np.isin(order, np.flatnonzero(~keep)).any()
    # the kept survivors in the same order as without `keep` (the ranking is per grasp, stable)
    assert order.tolist() == [i for i in everyone if keep[i]]
    assert order[0] == next(i for i in everyone if keep[i]) != everyone[0]
    assert rejected == int((keep & ~clear).sum()) < rejected_all
    assert len(scores) == len(order)


def test_nothing_kept_is_nothing_rejected(stages):
    order, scores, rejected = filter_and_rank(
        stages.T_model_hand, stages.points_model, np.zeros(NUM_GRASPS, dtype=bool)
    )
    assert order.shape == scores.shape == (0,) and rejected == 0


# ---------------------------------------------------------------- select_grasps


def test_T_base_hand_is_base_camera_model_hand(model, stages):
    selection = _select(model, stages, None)
    expected = stages.T_base_camera @ stages.T_camera_model @ stages.T_model_hand
    assert selection.T_base_hand.shape == (NUM_GRASPS, 4, 4)  # every sample, filtered or not
    np.testing.assert_allclose(selection.T_base_hand, expected, rtol=0, atol=1e-12)
    # (not vacuous: the camera pose moves the grasps by metres-scale amounts)
    assert np.abs(stages.T_base_camera @ stages.T_camera_model - np.eye(4)).max() > 0.1


def test_no_table_filter_rejects_nothing_for_the_table(model, stages):
    selection = _select(model, stages, None)
    order, scores, rejected = filter_and_rank(stages.T_model_hand, stages.points_model)
    assert selection.rejected_table == 0
    assert selection.order.tolist() == order.tolist()
    np.testing.assert_array_equal(selection.scores, scores)
    assert selection.rejected_collision == rejected > 0
    # a table above every grasp: the filter that table=None leaves out rejects them all, and
    # a grasp the table rejected is not counted again as a collision
    high = _select(model, stages, TableFilter(TablePlane.horizontal(10.0)))
    assert high.rejected_table == NUM_GRASPS
    assert high.rejected_collision == 0 and len(high.order) == 0


def test_the_default_ranking_is_the_models_evaluator(model, stages):
    assert model.evaluator is not None  # the shipped model holds one
    selection = _select(model, stages, None, ranking_by=None)
    z_p = model.encode_view(stages.points_model, None)
    order, scores, rejected = filter_and_rank(
        stages.T_model_hand, stages.points_model, None, model.evaluator, z_p
    )
    assert selection.ranking == "evaluator" and selection.rejected_collision == rejected
    assert selection.order.tolist() == order.tolist()
    np.testing.assert_allclose(selection.scores, scores, rtol=1e-6, atol=1e-9)
    heuristic = _select(model, stages, None)
    assert heuristic.ranking == "heuristic" and heuristic.order.tolist() != order.tolist()
    assert sorted(heuristic.order.tolist()) == sorted(order.tolist())  # same survivors
    with pytest.raises(ValueError, match="ranking must be one of"):
        _select(model, stages, None, ranking_by="best")


def test_order_holds_only_grasps_that_pass_both_filters(model, stages):
    # a table through the middle of the unfiltered grasps: about half of them reach it
    height = float(np.median(_lowest_z(_select(model, stages, None).T_base_hand)))
    table = TableFilter(TablePlane.horizontal(height), margin=0.0)
    selection = _select(model, stages, table)
    # the verdicts on the grasps this run sampled (a model that sees the table as points samples
    # for the table it is given); the same cloud, so the same model frame as `stages`
    T_base_model = stages.T_base_camera @ stages.T_camera_model
    T_model_hand = frames.invert_rigid(T_base_model) @ selection.T_base_hand
    above = _lowest_z(selection.T_base_hand) >= height
    clear = filters.clear_of_cloud(T_model_hand, stages.points_model)
    passing = above & clear
    assert (~above).any() and (above & ~clear).any() and passing.any()  # each verdict occurs
    assert sorted(selection.order.tolist()) == np.flatnonzero(passing).tolist()
    assert selection.rejected_table == int((~above).sum())
    assert selection.rejected_collision == int((above & ~clear).sum())
    assert np.all(np.diff(selection.scores) <= 0)
    np.testing.assert_allclose(
        selection.scores,
        ranking.score_grasps(T_model_hand[selection.order], stages.points_model),
        rtol=1e-12,
        atol=1e-12,
    )


def test_the_default_table_is_under_the_lowest_point_of_the_cloud(model, stages):
    """The default table is the plane through the cloud's lowest base-frame point: the same
    grasps, bit for bit, as that plane given (a table a millimetre off would be another table
    shown to the model, to the guidance and to the filter), and the filter's verdicts are those
    of the hulls against it. (The shipped model keeps clear of the table it is shown: over 40
    seeds one grasp at most reaches below it, so the verdicts are checked on every seed with
    a rejection.)"""
    points_base = frames.transform_points(stages.T_base_camera, stages.points_camera)
    height = float(points_base[:, 2].min())
    plane = height + TableFilter().margin
    T_base_model = stages.T_base_camera @ stages.T_camera_model  # the same cloud: same frame
    checked = 0
    for seed in range(40):
        default = _select(model, stages, TableFilter(), seed=seed)
        given = _select(model, stages, TableFilter(TablePlane.horizontal(height)), seed=seed)
        np.testing.assert_array_equal(default.T_base_hand, given.T_base_hand)
        np.testing.assert_array_equal(default.order, given.order)
        lowest = _lowest_z(default.T_base_hand)
        above = lowest >= plane
        if above.all():
            continue
        checked += 1
        T_model_hand = frames.invert_rigid(T_base_model) @ default.T_base_hand
        clear = filters.clear_of_cloud(T_model_hand, stages.points_model)
        assert default.rejected_table == int((~above).sum()) > 0
        assert sorted(default.order.tolist()) == np.flatnonzero(above & clear).tolist()
    assert checked >= 1


def test_a_shared_prepared_cloud_changes_nothing(stages):
    """`select_grasps` builds one `PreparedCloud` for guidance, filter and ranking: the filter,
    the score and `filter_and_rank` give the same bits with it as with the bare cloud."""
    T, cloud = stages.T_model_hand, stages.points_model
    prepared = guidance.PreparedCloud(cloud)
    np.testing.assert_array_equal(
        filters.clear_of_cloud(T, prepared), filters.clear_of_cloud(T, cloud)
    )
    shared, alone = ranking.score_terms(T, prepared), ranking.score_terms(T, cloud)
    for name in ranking.TERMS:
        np.testing.assert_array_equal(shared[name], alone[name])
    for a, b in zip(filter_and_rank(T, prepared), filter_and_rank(T, cloud), strict=True):
        np.testing.assert_array_equal(a, b)
