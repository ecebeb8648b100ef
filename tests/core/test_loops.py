"""The compiled loops (`gdn_core.loops`, `_loops.c`) and their cell lists
(`gdn_core.loops.CellList`): brute-force sums at every cell size and on adversarial clouds
(hypothesis), and bad arguments (shapes, NaN, ±inf) refused before they reach C."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gdn_core import loops, loops_numpy


def _brute_terms(x, thresholds, levers, points):
    """Cost and [force, torque] per pose over every sphere × point pair."""
    diff = x[:, :, None, :] - points[None, None]  # (B, S, N, 3)
    d = np.linalg.norm(diff, axis=-1)
    thr = thresholds[None, :, None]
    active = d < thr
    cost = np.where(active, thr - d, 0.0).sum(axis=(1, 2))
    unit = diff / np.where(d > 0, d, 1.0)[..., None]
    g = -np.where((active & (d > 0))[..., None], unit, 0.0).sum(axis=2)  # (B, S, 3)
    torque = np.cross(x - levers[:, None], g).sum(axis=1)
    return cost, np.concatenate([g.sum(axis=1), torque], axis=1)


@pytest.mark.parametrize("cell", [0.004, 0.013, 0.05, 1.0])
def test_overlap_sums_and_gaps_equal_brute_force_at_any_cell_size(cell):
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.05, 0.05, (400, 3))
    x = rng.uniform(-0.09, 0.09, (7, 5, 3))  # some spheres outside the grid's box
    thresholds = rng.uniform(0.005, 0.03, 5)
    levers = rng.normal(size=(7, 3)) * 0.05
    cells = loops.build_cell_list(points, cell)
    cost, grad = loops.overlap_terms(x, thresholds, levers, cells)
    c_ref, g_ref = _brute_terms(x, thresholds, levers, points)
    assert np.count_nonzero(c_ref) >= 4 and np.count_nonzero(c_ref == 0.0) >= 1
    np.testing.assert_allclose(cost, c_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(grad, g_ref, rtol=1e-12, atol=1e-12)
    flat = x.reshape(-1, 3)
    radii = np.tile(thresholds, 7)
    gaps = loops.sphere_gaps(flat, radii, 0.01, cells)
    d = np.linalg.norm(flat[:, None] - points[None], axis=-1).min(axis=1)
    np.testing.assert_allclose(gaps, np.minimum(d - radii, 0.01), rtol=0, atol=1e-15)
    assert (gaps < 0).any() and (gaps == 0.01).any()


def test_a_cell_list_holds_every_point_in_its_cell():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(500, 3)) * [0.1, 0.02, 0.05]
    c = loops.build_cell_list(points, 0.01)
    assert sorted(map(tuple, c.points)) == sorted(map(tuple, points))
    for k in np.flatnonzero(np.diff(c.starts)):
        i, j, m = np.unravel_index(k, c.dims)
        inside = c.points[c.starts[k] : c.starts[k + 1]]
        q = np.floor((inside - c.lo) / c.cell).astype(int)
        assert (q == [i, j, m]).all()


def test_loops_refuse_inconsistent_arguments():
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="starts must have shape"):
        loops.CellList(points, np.array([0, 4]), np.zeros(3), 0.1, np.array([1, 1, 2]))
    with pytest.raises(ValueError, match="ascend"):
        loops.CellList(points, np.array([0, 4, 3]), np.zeros(3), 0.1, np.array([1, 1, 2]))
    with pytest.raises(ValueError, match="points must have shape"):
        loops.CellList(points, np.array([0, 2, 5]), np.zeros(3), 0.1, np.array([1, 1, 2]))
    with pytest.raises(ValueError, match="cell must be > 0"):
        loops.CellList(points, np.array([0, 2, 4]), np.zeros(3), 0.0, np.array([1, 1, 2]))
    cells = loops.build_cell_list(np.eye(3), 0.5)
    with pytest.raises(ValueError, match="thresholds must have shape"):
        loops.overlap_terms(np.zeros((2, 4, 3)), np.ones(3), np.zeros((2, 3)), cells)
    with pytest.raises(ValueError, match="levers must have shape"):
        loops.overlap_terms(np.zeros((2, 4, 3)), np.ones(4), np.zeros((3, 3)), cells)
    with pytest.raises(ValueError, match="radii must have shape"):
        loops.sphere_gaps(np.zeros((5, 3)), np.ones(4), 0.01, cells)
    with pytest.raises(ValueError, match="1 ≤ m ≤ n"):
        loops.farthest_points(np.zeros((3, 4)), 0, 5)
    with pytest.raises(ValueError, match="p must have shape"):
        loops.farthest_points(np.zeros((4, 3)), 0, 2)
    with pytest.raises(ValueError, match="points must have shape"):
        loops.build_cell_list(np.zeros((0, 3)), 0.1)
    with pytest.raises(ValueError, match="must have shape"):
        loops.rotvec_to_rotmat(np.zeros((4, 6)))  # 24 numbers, but not (..., 3)
    with pytest.raises(ValueError, match="must have shape"):
        loops.rotmat_to_rotvec(np.zeros((2, 9)))


def test_igso3_quantiles_equal_the_numpy_interpolation():
    """The C table lookup against the NumPy form it replaced, at scales below, inside and above
    the table's grid (ε = 0 included) and levels at and between the knots (0 and 1 included)."""
    from gdn_core.igso3 import igso3_angle_from_uniform, igso3_inverse_cdf_table

    eps_grid, u_grid, table = igso3_inverse_cdf_table()
    rng = np.random.default_rng(5)
    eps = np.concatenate(
        [[0.0, 1e-5, eps_grid[0], eps_grid[-1], 9.0], 10 ** rng.uniform(-4, 1, 300)]
    )
    u = np.concatenate([[0.0, 1.0, u_grid[7], 0.5, 1.0], rng.uniform(0, 1, 300)])
    j = np.clip(np.searchsorted(u_grid, u, side="right") - 1, 0, u_grid.size - 2)
    wu = (u - u_grid[j]) / (u_grid[j + 1] - u_grid[j])
    log_grid = np.log(eps_grid)
    log_eps = np.log(np.clip(eps, eps_grid[0], eps_grid[-1]))
    step = (log_grid[-1] - log_grid[0]) / (eps_grid.size - 1)
    i = np.clip(np.floor((log_eps - log_grid[0]) / step).astype(np.int64), 0, eps_grid.size - 2)
    t = np.clip((log_eps - log_grid[i]) / (log_grid[i + 1] - log_grid[i]), 0.0, 1.0)
    lo = table[i, j] + wu * (table[i, j + 1] - table[i, j])
    up = table[i + 1, j] + wu * (table[i + 1, j + 1] - table[i + 1, j])
    expected = lo ** (1 - t) * up**t * (np.minimum(eps, eps_grid[0]) / eps_grid[0])
    got = igso3_angle_from_uniform(eps, u)
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=0)
    assert got[0] == 0.0 and got.shape == eps.shape
    assert igso3_angle_from_uniform(eps.reshape(5, -1), u.reshape(5, -1)).shape == (5, 61)


# ---- adversarial input, property-based


COORD = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(
    data=st.data(),
    n=st.integers(1, 40),
    b=st.integers(1, 4),
    s=st.integers(1, 3),
    cell=st.sampled_from([1e-4, 0.01, 0.3, 50.0]),
    spread=st.sampled_from([1e-6, 0.05, 10.0, 1e4]),
)
def test_the_sphere_loops_match_brute_force_on_adversarial_clouds(data, n, b, s, cell, spread):
    """Clouds from a point to 10 km wide, spheres anywhere (far outside the grid too),
    thresholds from 0 to 100 m, cells from 0.1 mm to 50 m: the loops' sums are the brute
    force's."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    points = rng.uniform(-spread, spread, (n, 3))
    x = np.array(data.draw(st.lists(COORD, min_size=3 * b * s, max_size=3 * b * s))).reshape(
        b, s, 3
    ) * (spread / 1e4)
    thresholds = np.array(data.draw(st.lists(st.floats(0.0, 100.0), min_size=s, max_size=s)))
    levers = rng.normal(size=(b, 3))
    cells = loops.build_cell_list(points, cell)
    cost, grad = loops.overlap_terms(x, thresholds, levers, cells)
    c_ref, g_ref = _brute_terms(x, thresholds, levers, points)
    np.testing.assert_allclose(cost, c_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(grad, g_ref, rtol=1e-9, atol=1e-7)
    flat, radii = x.reshape(-1, 3), np.tile(thresholds, b)
    gaps = loops.sphere_gaps(flat, radii, 5.0, cells)
    d = np.linalg.norm(flat[:, None] - points[None], axis=-1).min(axis=1)
    np.testing.assert_allclose(gaps, np.minimum(d - radii, 5.0), rtol=1e-12, atol=1e-9)


NON_FINITE = st.sampled_from([np.nan, np.inf, -np.inf])


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(bad=NON_FINITE, where=st.integers(0, 5))
def test_every_loop_refuses_nan_and_inf(bad, where):
    """A NaN or ±inf anywhere in a loop's input is a ValueError naming it, never a call into C
    (which would cast it to an integer index)."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.05, 0.05, (30, 3))
    cells = loops.build_cell_list(points, 0.01)
    x = rng.uniform(-0.05, 0.05, (2, 3, 3))
    x.flat[where] = bad
    with pytest.raises(ValueError, match="x must be finite"):
        loops.overlap_terms(x, np.full(3, 0.01), np.zeros((2, 3)), cells)
    with pytest.raises(ValueError, match="x must be finite"):
        loops.sphere_gaps(x.reshape(-1, 3), np.full(6, 0.01), 0.01, cells)
    thresholds = np.full(3, 0.01)
    thresholds[where % 3] = bad
    with pytest.raises(ValueError, match="thresholds must be finite"):
        loops.overlap_terms(np.zeros_like(x), thresholds, np.zeros((2, 3)), cells)
    cloud = points.copy()
    cloud.flat[where] = bad
    with pytest.raises(ValueError, match="points must be finite"):
        loops.build_cell_list(cloud, 0.01)
    with pytest.raises(ValueError, match="p must be finite"):
        loops.farthest_points(cloud.T.copy(), 0, 5)
    R = np.tile(np.eye(3), (2, 1, 1))
    R.flat[where] = bad
    with pytest.raises(ValueError, match="must be finite"):
        loops.rotmat_to_rotvec(R)
    with pytest.raises(ValueError, match="must be finite"):
        loops.rotmat_to_quat(R)
    with pytest.raises(ValueError, match="must be finite"):
        loops.rotvec_to_rotmat(np.full((2, 3), bad))
    T = np.tile(np.eye(4), (2, 1, 1))
    T.flat[where] = bad
    with pytest.raises(ValueError, match="T must be finite"):
        loops.table_terms(T, np.array([0, 0, 1.0]), 0.0, 0.01, np.zeros((4, 3)), 0.1)
    with pytest.raises(ValueError, match="reach must be finite"):
        loops.table_terms(
            np.tile(np.eye(4), (2, 1, 1)), np.array([0, 0, 1.0]), 0.0, 0.01, np.zeros((4, 3)), bad
        )
    with pytest.raises(ValueError, match="T_hand_frame must be finite"):
        loops.hand_crop_points(points, T, 4, np.full(3, -0.1), np.full(3, 0.1), 0.1)
    with pytest.raises(ValueError, match="points must be finite"):
        loops.hand_crop_points(cloud, np.tile(np.eye(4), (2, 1, 1)), 4, -np.ones(3), np.ones(3), 0)
    eps = np.full(4, 0.5)
    eps[where % 4] = bad
    grid = np.linspace(0.1, 1.0, 5)
    with pytest.raises(ValueError, match="eps must be finite"):
        loops.igso3_quantiles(eps, np.full(4, 0.5), grid, np.log(grid), grid, np.ones((5, 5)))


# ---- the NumPy twins (`gdn_core.loops_numpy`): what runs without the compiled library


@pytest.mark.skipif(not loops.NATIVE, reason="the compiled loops are not built here")
@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), b=st.integers(1, 6))
def test_every_numpy_twin_gives_its_loops_numbers(seed, n, b):
    """Each C loop against its NumPy twin on the same checked arguments: the sphere sums and
    the table's to 1e-12 (other summation orders), the rest exactly."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.05, 0.05, (n, 3))
    x = rng.uniform(-0.08, 0.08, (b, 5, 3))
    thresholds = rng.uniform(0.0, 0.03, 5)
    levers = rng.normal(size=(b, 3)) * 0.05
    cells = loops.build_cell_list(points, float(rng.choice([0.004, 0.02, 1.0])))
    for got, want in zip(
        loops_numpy.overlap_terms(x, thresholds, levers, cells),
        loops.overlap_terms(x, thresholds, levers, cells),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    flat, radii = x.reshape(-1, 3), np.tile(thresholds, b)
    np.testing.assert_allclose(
        loops_numpy.sphere_gaps(flat, radii, 0.01, cells),
        loops.sphere_gaps(flat, radii, 0.01, cells),
        rtol=0,
        atol=1e-15,
    )
    p = rng.normal(size=(3, n))
    m = int(rng.integers(1, n + 1))
    np.testing.assert_array_equal(
        loops_numpy.farthest_points(p, 0, m), loops.farthest_points(p, 0, m)
    )
    v = rng.normal(size=(b * 7, 3)) * rng.choice([1e-7, 1.0, 3.0], size=(b * 7, 1))
    np.testing.assert_array_equal(loops_numpy.rotvec_to_rotmat(v), loops.rotvec_to_rotmat(v))
    R = loops.rotvec_to_rotmat(v)
    np.testing.assert_array_equal(loops_numpy.rotmat_to_quat(R), loops.rotmat_to_quat(R))
    np.testing.assert_array_equal(loops_numpy.rotmat_to_rotvec(R), loops.rotmat_to_rotvec(R))
    T = np.tile(np.eye(4), (b, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R[:b], rng.normal(scale=0.05, size=(b, 3))
    vertices = rng.normal(scale=0.05, size=(12, 3))
    normal = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    for got, want in zip(
        loops_numpy.table_terms(T, normal, 0.01, 0.002, vertices, 0.15),
        loops.table_terms(T, normal, 0.01, 0.002, vertices, 0.15),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    from gdn_core.igso3 import igso3_inverse_cdf_table

    eps_grid, u_grid, table = igso3_inverse_cdf_table()
    eps, u = 10 ** rng.uniform(-5, 1, 50), rng.uniform(0, 1, 50)
    args = (eps, u, eps_grid, np.log(eps_grid), u_grid, table)
    np.testing.assert_array_equal(loops_numpy.igso3_quantiles(*args), loops.igso3_quantiles(*args))
    # the evaluator's crops: the same points in the same slots (matrix products summed in
    # another order: to 1e-15), full and partial crops, k above and below the points inside
    T_hand = np.tile(np.eye(4), (b, 1, 1))
    T_hand[:, :3, :3], T_hand[:, :3, 3] = R[-b:], rng.normal(scale=0.03, size=(b, 3))
    lo, hi = np.array([-0.03, -0.07, -0.065]), np.array([0.03, 0.07, 0.025])
    for k in (1, 7, n + 3):
        crop, count = loops.hand_crop_points(points, T_hand, k, lo, hi, 0.01)
        twin_crop, twin_count = loops_numpy.hand_crop_points(points, T_hand, k, lo, hi, 0.01)
        np.testing.assert_array_equal(twin_count, count)
        np.testing.assert_allclose(twin_crop, crop, rtol=0, atol=1e-15)


_WITHOUT_LIBRARY = """
import importlib.util, json, warnings
real = importlib.util.find_spec
importlib.util.find_spec = lambda name, *a: None if name == "gdn_core._loops" else real(name, *a)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from gdn_core import loops
importlib.util.find_spec = real
print(json.dumps([loops.NATIVE, [str(w.message) for w in caught]]))
"""


def test_without_the_library_the_loops_warn_and_run_their_numpy_twins():
    import json
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-c", _WITHOUT_LIBRARY], capture_output=True, text=True, check=True
    )
    native, messages = json.loads(result.stdout)
    assert native is False
    assert any("not built" in m and "NumPy loops run instead" in m for m in messages)


_PIPELINE_ON_TWINS = """
import json, os
import numpy as np
from gdn_core import loops, loops_numpy
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
assert not loops.NATIVE
with np.load("tests/fixtures/golden_pipeline.npz") as z:
    golden = dict(z)
request = GraspRequest(
    points=golden["points_camera"].tolist(), camera_pose=golden["T_base_camera"].tolist(),
    num_grasps=100, top_k=20, seed=7, table={"guide": False}, ranking="heuristic",
)
response = GraspPipeline(ServiceSettings(denoiser_precision="fp32")).run(request)
poses = np.array([g.pose for g in response.grasps])
print(json.dumps(float(np.abs(poses - golden["ddim_guided_poses"]).max())))
"""


@pytest.mark.slow
def test_the_pipeline_on_the_numpy_twins_gives_the_golden_grasps():
    """GDN_NATIVE_LOOPS=0: the service's pipeline, every loop in NumPy, returns the golden
    fixture's grasps for its guided DDIM request, within the golden test's tolerance."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, loops.NATIVE_SETTING: "0"}
    result = subprocess.run(
        [sys.executable, "-c", _PIPELINE_ON_TWINS], cwd=repo, env=env, capture_output=True,
        text=True,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout) < 1e-4  # POSE_ATOL of tests/service/test_golden.py
