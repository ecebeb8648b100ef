"""The SDK over gRPC (`GraspClient("grpc://…")`) against a real server: the same results as over
REST, the same exception with REST's status, model(), ready(), the async twin, and retries of
RESOURCE_EXHAUSTED honouring retry-after-ms."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from gdn_client import AsyncGraspClient, GraspClient, GraspServiceError, RetryPolicy


def test_grpc_and_rest_clients_return_the_same(grpc_server, mug_view):
    points, T = mug_view
    with (
        GraspClient(grpc_server.url) as rest,
        GraspClient(grpc_server.grpc_url, timeout=30) as grpc_,
    ):
        assert grpc_.protocol == "grpc" and grpc_.ready()
        a = rest.grasps(points, T, num_grasps=20, top_k=5, seed=4)
        b = grpc_.grasps(points, T, num_grasps=20, top_k=5, seed=4)
        assert grpc_.model() == rest.model()
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.scores, b.scores)
    assert a.response.counts == b.response.counts


def test_errors_are_the_same_exception(grpc_server, mug_view):
    with GraspClient(grpc_server.grpc_url) as client, pytest.raises(GraspServiceError) as info:
        client.grasps(mug_view[0], np.diag([1.0, 2.0, 1.0, 1.0]), seed=0)
    assert info.value.status == 422 and info.value.grpc_code == "INVALID_ARGUMENT"
    assert info.value.error.details[0].field == "camera_pose"
    assert "orthonormal" in str(info.value)


def test_async_grpc_client_matches_the_sync_one(grpc_server, mug_view):
    points, T = mug_view
    with GraspClient(grpc_server.grpc_url) as client:
        sync = client.grasps(points, T, num_grasps=20, seed=9)

    async def go():
        async with AsyncGraspClient(grpc_server.grpc_url) as client:
            assert await client.ready()
            return await client.grasps(points, T, num_grasps=20, seed=9)

    assert np.array_equal(sync.poses, asyncio.run(go()).poses)


def test_large_clouds_travel_packed(grpc_server, mug_view):
    rng = np.random.default_rng(0)
    points = np.repeat(mug_view[0], 6, axis=0) + rng.normal(0, 1e-4, (6 * len(mug_view[0]), 3))
    with GraspClient(grpc_server.grpc_url) as client:
        assert len(client.grasps(points, mug_view[1], num_grasps=10, seed=0).poses) <= 10


def test_unreachable_is_unavailable_after_retries():
    retry = RetryPolicy(attempts=2, base_delay_s=0.01)
    with GraspClient("grpc://127.0.0.1:1", timeout=2, retry=retry) as client:
        assert not client.ready()
        with pytest.raises(GraspServiceError) as info:
            client.model()
    assert info.value.status == 503 and info.value.grpc_code == "UNAVAILABLE"


def test_busy_is_retried_after_retry_after_ms_and_size_errors_are_not():
    policy = RetryPolicy(attempts=3)
    assert policy.next_grpc_delay(0, "RESOURCE_EXHAUSTED", "250") == 0.25
    assert policy.next_grpc_delay(0, "RESOURCE_EXHAUSTED", None) is None  # over the size limit
    assert policy.next_grpc_delay(0, "UNAVAILABLE", None) is not None
    assert policy.next_grpc_delay(2, "UNAVAILABLE", None) is None  # the last attempt
    assert policy.next_grpc_delay(0, "INVALID_ARGUMENT", None) is None


def test_unknown_schemes_are_refused():
    with pytest.raises(ValueError, match="scheme"):
        GraspClient("ftp://127.0.0.1:1")


def _rendered(mug_view, zbuffer):
    """(depth (H, W) m, mask (H, W), intrinsics, T, the mask's points): the mug's points
    z-buffered into a 320 × 240 image, a wall at 1.5 m behind it."""
    from gdn_core.camera import Intrinsics, depth_to_points

    points, T = mug_view
    K = Intrinsics.from_fov(40.0, 320, 240)
    depth, mask = zbuffer(points, K, 1.5)
    depth = depth.astype(np.float32)
    sent = depth_to_points(np.where(mask, depth, 0.0).astype(np.float64), K)
    return depth, mask, K, T, sent


def test_grasps_from_depth_are_those_of_its_points_over_rest_and_grpc(
    grpc_server, mug_view, zbuffer
):
    depth, mask, K, T, sent = _rendered(mug_view, zbuffer)
    options = dict(num_grasps=20, top_k=5, seed=4)
    with (
        GraspClient(grpc_server.url) as rest,
        GraspClient(grpc_server.grpc_url, timeout=30) as grpc_,
    ):
        by_points = rest.grasps(sent, T, **options)
        for client in (rest, grpc_):
            by_depth = client.grasps_from_depth(depth, K, mask, T, **options)
            assert np.array_equal(by_depth.poses, by_points.poses)
            assert by_depth.response.counts == by_points.response.counts
        # the pixels outside the mask as the scene, as scene_points would send them
        with_scene = grpc_.grasps_from_depth(depth, K, mask, T, scene=True, **options)
        listed = rest.grasps(sent, T, scene_points=_outside(depth, mask, K), **options)
        assert np.array_equal(with_scene.poses, listed.poses)
        dict_k = {n: getattr(K, n) for n in ("fx", "fy", "cx", "cy", "width", "height")}
        png = rest.grasps_from_depth(
            depth, dict_k, mask, T, encoding="png16_mm", mask_form="png", **options
        )
        assert len(png.poses) > 0

    async def go():
        async with AsyncGraspClient(grpc_server.grpc_url) as client:
            return await client.grasps_from_depth(depth, K, mask, T, **options)

    assert np.array_equal(asyncio.run(go()).poses, by_points.poses)


def _outside(depth, mask, K) -> np.ndarray:
    from gdn_core.camera import depth_to_points

    return depth_to_points(np.where(mask, 0.0, depth).astype(np.float64), K)


def _established(port: int) -> int:
    """Established TCP connections (IPv4 and IPv6) whose local port is `port` (the server's
    side of its clients' connections), from /proc/net/tcp*."""
    count = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        path = Path(table)
        if not path.exists():
            continue
        rows = path.read_text().splitlines()[1:]
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            count += state == "01" and int(local.rsplit(":", 1)[1], 16) == port
    return count


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux's /proc/net/tcp")
def test_each_grpc_client_has_its_own_connection(grpc_server, mug_view):
    """Two clients of one process, two connections: gRPC's global subchannel pool would share
    one between them, and with several workers on the port (SO_REUSEPORT spreads connections,
    not calls) every client of the process would reach the same worker."""
    points, T = mug_view
    before = _established(grpc_server.grpc_port)
    with GraspClient(grpc_server.grpc_url) as a, GraspClient(grpc_server.grpc_url) as b:
        a.grasps(points, T, num_grasps=10, top_k=1, seed=0)
        b.grasps(points, T, num_grasps=10, top_k=1, seed=0)
        assert _established(grpc_server.grpc_port) - before == 2
