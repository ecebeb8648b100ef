import itertools
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from gdn_data.candidates import CandidateParams, GripperPenetrationTest
from gdn_train.metrics import (
    box_plot,
    grasp_cost_matrix,
    grasp_emd,
    markdown_table,
    open_gripper_collisions,
    sample_equal_size,
    summarise,
)


def _random_poses(n: int, rng: np.random.Generator, spread: float = 0.1) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = spread * rng.normal(size=(n, 3))
    return T


def test_cost_matrix_matches_a_per_pair_reference():
    rng = np.random.default_rng(0)
    T_a, T_b = _random_poses(5, rng), _random_poses(7, rng)
    cost = grasp_cost_matrix(T_a, T_b)
    assert cost.shape == (5, 7)
    for k in range(5):
        for m in range(7):
            theta = Rotation.from_matrix(T_a[k, :3, :3].T @ T_b[m, :3, :3]).magnitude()
            dist = np.linalg.norm(T_a[k, :3, 3] - T_b[m, :3, 3])
            assert cost[k, m] == pytest.approx(dist + 1.0 - math.cos(theta), abs=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_emd_is_the_brute_force_minimum_over_matchings(n):
    rng = np.random.default_rng(n)
    T_a, T_b = _random_poses(n, rng), _random_poses(n, rng)
    cost = grasp_cost_matrix(T_a, T_b)
    best = min(cost[np.arange(n), list(p)].mean() for p in itertools.permutations(range(n)))
    assert grasp_emd(T_a, T_b) == pytest.approx(best, abs=1e-12)


def test_emd_is_zero_for_a_permuted_copy_and_symmetric():
    rng = np.random.default_rng(1)
    T_a = _random_poses(40, rng)
    assert grasp_emd(T_a, T_a[rng.permutation(40)]) == pytest.approx(0.0, abs=1e-12)
    T_b = _random_poses(40, rng)
    assert grasp_emd(T_a, T_b) > 0.1
    assert grasp_emd(T_a, T_b) == pytest.approx(grasp_emd(T_b, T_a), abs=1e-12)


def test_emd_known_values():
    rng = np.random.default_rng(2)
    T_a = _random_poses(20, rng)
    # A common offset d costs exactly |d| under any matching (triangle inequality on the sum).
    shifted = T_a.copy()
    shifted[:, :3, 3] += [0.03, -0.04, 0.0]
    assert grasp_emd(T_a, shifted) == pytest.approx(0.05, abs=1e-12)
    # 180° about each grasp's own x: 1 − cos π = 2; grasps 5 m apart keep the identity matching.
    far = T_a[:3].copy()
    far[:, :3, 3] = [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0]]
    flipped = far.copy()
    flipped[:, :3, :3] = far[:, :3, :3] @ Rotation.from_euler("x", 180, degrees=True).as_matrix()
    assert grasp_emd(far, flipped) == pytest.approx(2.0, abs=1e-12)
    # 90° (1 − cos = 1) plus a 2 cm shift on one grasp
    turned = far[:1].copy()
    turned[0, :3, :3] = turned[0, :3, :3] @ Rotation.from_euler("z", 90, degrees=True).as_matrix()
    turned[0, :3, 3] += [0.0, 0.0, 0.02]
    assert grasp_emd(far[:1], turned) == pytest.approx(1.02, abs=1e-12)


def test_emd_rejects_bad_sets():
    rng = np.random.default_rng(3)
    T = _random_poses(4, rng)
    with pytest.raises(ValueError, match="differ in size"):
        grasp_emd(T, T[:3])
    with pytest.raises(ValueError, match=r"\(n, 4, 4\)"):
        grasp_emd(T[:, :3, :3], T[:, :3, :3])
    with pytest.raises(ValueError, match="empty"):
        grasp_emd(T[:0], T[:0])
    with pytest.raises(ValueError, match=r"\(n, 4, 4\)"):
        grasp_cost_matrix(T[0], T)


def test_sample_equal_size_draws_rows_of_the_set():
    T = np.tile(np.eye(4), (10, 1, 1))
    T[:, 0, 3] = np.arange(10)  # the x translation names each pose
    down = sample_equal_size(T, 6, np.random.default_rng(0))
    assert down.shape == (6, 4, 4)
    assert len(np.unique(down[:, 0, 3])) == 6  # without replacement
    full = sample_equal_size(T, 10, np.random.default_rng(0))
    assert np.array_equal(np.sort(full[:, 0, 3]), np.arange(10.0))  # m = n: a permutation
    up = sample_equal_size(T[:3], 50, np.random.default_rng(0))
    assert up.shape == (50, 4, 4)
    assert set(up[:, 0, 3]) == {0.0, 1.0, 2.0}  # with replacement, only rows of T
    again = sample_equal_size(T[:3], 50, np.random.default_rng(0))
    assert np.array_equal(up, again)
    with pytest.raises(ValueError, match="empty"):
        sample_equal_size(T[:0], 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="n must be"):
        sample_equal_size(T, 0, np.random.default_rng(0))


@pytest.fixture(scope="module")
def box():
    return trimesh.creation.box(extents=(0.04, 0.06, 0.10))


def _top_down(palm_height: float) -> np.ndarray:
    """A top-down hand over the box (top face z = 0.05), fingers along x (the 4 cm side, open to
    8 cm: 2 cm clear each side), hand origin palm_height above the top face."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    T[:3, 3] = [0.0, 0.0, 0.05 + palm_height]
    return T


def test_open_gripper_collisions_count_penetration_not_the_sampler_clearance(box):
    # The hand collision hull's lowest point touches the top face at palm_height ≈ 0.0660 m.
    straddle = _top_down(0.105 - 0.02)  # grasp centre 2 cm below the top, fingers around the box
    near_miss = _top_down(0.067)  # palm ~1 mm above the top face
    grazing = _top_down(0.065)  # palm ~1 mm into the box
    buried = _top_down(0.025)  # palm 4 cm deep
    away = _top_down(0.5)
    T = np.stack([straddle, near_miss, grazing, buried, away])
    hits = open_gripper_collisions(box, T, np.random.default_rng(0))
    assert hits.dtype == bool
    assert hits.tolist() == [False, False, True, True, False]
    # the sampler's 1.5 mm clearance would call the near miss a collision: the metric must not
    sampler = GripperPenetrationTest(box, CandidateParams(), np.random.default_rng(0))
    assert sampler(T[1:2], clearance=CandidateParams().clearance).tolist() == [True]
    assert open_gripper_collisions(box, T[:0], np.random.default_rng(0)).shape == (0,)
    with pytest.raises(ValueError, match=r"\(n, 4, 4\)"):
        open_gripper_collisions(box, straddle, np.random.default_rng(0))


def test_summarise_ignores_nan():
    s = summarise([1.0, 2.0, float("nan"), 4.0])
    assert s["n"] == 3
    assert s["mean"] == pytest.approx(7.0 / 3.0)
    assert s["std"] == pytest.approx(np.std([1.0, 2.0, 4.0]))
    empty = summarise([float("nan")])
    assert empty["n"] == 0 and math.isnan(empty["mean"]) and math.isnan(empty["std"])
    with pytest.raises(ValueError, match="1-D"):
        summarise(np.zeros((2, 2)))


def test_markdown_table_formats_cells():
    rows = [
        {"method": "GDN", "success": 0.80354, "emd": 0.41},
        {"method": "CVAE|v2", "success": 0.7031},
    ]
    columns = [("method", "Method", ""), ("success", "Success", ".1%"), ("emd", "EMD", ".3f")]
    assert markdown_table(rows, columns) == (
        "| Method | Success | EMD |\n"
        "|---|---|---|\n"
        "| GDN | 80.4% | 0.410 |\n"
        "| CVAE\\|v2 | 70.3% | n/a |\n"
    )
    with pytest.raises(ValueError, match="column"):
        markdown_table(rows, [])


def test_box_plot_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    groups = {
        "GDN (DDPM, alpha=0.75)": list(rng.uniform(0.6, 0.9, 20)),
        "SE(3)-DiffusionFields": [*rng.uniform(0.5, 0.9, 20), float("nan")],
        "CVAE": list(rng.uniform(0.4, 0.8, 20)),
        "ground truth": [],
    }
    path = box_plot(groups, "success rate", "CAT10", tmp_path / "figs" / "success.png")
    data = path.read_bytes()
    assert path == tmp_path / "figs" / "success.png"
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000
    with pytest.raises(ValueError, match="at least one group"):
        box_plot({}, "EMD", "CAT10", tmp_path / "empty.png")
    with pytest.raises(ValueError, match="no values"):
        box_plot({"GDN": [float("nan")]}, "EMD", "CAT10", tmp_path / "nan.png")
