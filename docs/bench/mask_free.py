"""What a mask-free request costs over a masked one: the same 640 × 480 depth image of a mug on
the table, sent with its mask (`GraspClient.grasps_from_depth`) and with a target pixel instead
(`GraspClient.grasps_at`: the service segments the object), interleaved one by one against one
local service (two workers of one thread, as `gdn bench`), so both see the same VM.

    python docs/bench/mask_free.py [--requests 60] [--json docs/bench/mask_free.json]

Prints the p50 / p90 of each, their difference (issue 31's target: ≤ 15 ms), and the service's
own stage times (`timings_ms`) of each kind.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np
import trimesh

from gdn_client import GraspClient
from gdn_core.camera import Intrinsics
from gdn_data.config import TableSceneParams
from gdn_data.table_scenes import sample_rests, table_camera_poses, table_mesh
from gdn_eval.bench import _SERVER_ENV
from gdn_service.local import LocalServer
from gdn_sim import objects, views

MODEL = Path(__file__).resolve().parents[2] / "models" / "gdn-default"


def mug_on_table(seed: int = 0) -> tuple[np.ndarray, np.ndarray, Intrinsics, np.ndarray]:
    """(depth (480, 640), mask (480, 640), intrinsics, T_base_camera) of a test mug at rest."""
    spec = objects.default_test_objects(("mug",))["mug"][0]
    mesh = objects.load_mesh(spec)
    rng = np.random.default_rng(seed)
    mesh_world = mesh.copy().apply_transform(sample_rests(mesh, 1, rng)[0][0])
    centre = 0.5 * (mesh_world.bounds[0] + mesh_world.bounds[1])
    T, _ = table_camera_poses(centre, TableSceneParams(), 480, rng)[0]
    K = Intrinsics.from_fov(55.0, 640, 480)
    render = views.cast_camera_rays(trimesh.util.concatenate([mesh_world, table_mesh()]), T, K)
    mask = (render.face_index >= 0) & (render.face_index < len(mesh_world.faces))
    return render.depth, mask, K, T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=60)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    depth, mask, K, T = mug_on_table()
    rows, cols = np.nonzero(mask)
    k = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
    pixel = (int(cols[k]), int(rows[k]))  # (u, v): the mask's pixel nearest its middle
    options = dict(num_grasps=100, table={"height": 0.0}, seed=0)
    server = LocalServer(MODEL, workers=2, env=_SERVER_ENV)
    kinds = {"masked": [], "target": []}
    stages: dict[str, list[dict]] = {"masked": [], "target": []}
    try:
        server.wait_ready(120.0, streak=20)
        with GraspClient(server.url, timeout=30.0) as client:
            send = {
                "masked": lambda: client.grasps_from_depth(depth, K, mask, T, **options),
                "target": lambda: client.grasps_at(depth, T, intrinsics=K, pixel=pixel, **options),
            }
            for _ in range(5):  # warm both paths
                for f in send.values():
                    f()
            for _ in range(args.requests):
                for name, f in send.items():
                    t0 = time.perf_counter()
                    result = f()
                    kinds[name].append(1000.0 * (time.perf_counter() - t0))
                    stages[name].append(result.response.timings_ms.model_dump())
    finally:
        server.stop()
    report = {
        "date": date.today().isoformat(),
        "machine": f"{platform.node()} ({platform.processor() or platform.machine()})",
        "image": [640, 480],
        "object_pixels": int(mask.sum()),
        "requests": args.requests,
        "p50_ms": {n: float(np.percentile(v, 50)) for n, v in kinds.items()},
        "p90_ms": {n: float(np.percentile(v, 90)) for n, v in kinds.items()},
        "stages_p50_ms": {
            n: {key: float(np.median([s[key] for s in v])) for key in v[0]}
            for n, v in stages.items()
        },
    }
    report["p50_difference_ms"] = report["p50_ms"]["target"] - report["p50_ms"]["masked"]
    text = json.dumps(report, indent=1)
    print(text)
    if args.json is not None:
        args.json.write_text(text)


if __name__ == "__main__":
    main()
