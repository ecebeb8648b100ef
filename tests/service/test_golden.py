"""Behaviour pinned: the shipped model, a fixed view and seeds give the grasps, scores and counts
recorded in tests/fixtures/golden_pipeline.npz. A change that moves a sampled grasp, a filter
verdict or a ranking fails here; a deliberate change of behaviour (a new shipped model) rewrites
the fixture and says why in its commit. (The packages' re-layering kept the fixture bit for bit;
the table-aware model of session 11 rewrote it; the learned evaluator added "evaluator_ranked" and
kept the others, which rank by the heuristic, bit for bit. The compiled sphere × point loops of
session 15 summed in another order: the fixture was rewritten with the same counts and grasps,
which moved by at most 6e-10 (DDIM), 8e-6 (DDPM's 100 steps) and scores by 1 ulp; SO(3) Exp and
Log in C then moved them by at most 8e-11 (DDIM) and 5e-7 (DDPM), the IGSO(3) quantiles in C by
9e-14 (DDIM) and 5e-7 (DDPM).)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings

GOLDEN = Path(__file__).resolve().parents[1] / "fixtures" / "golden_pipeline.npz"
# (the table's half-space guidance came later: these requests turn it off, to pin what they did;
# the learned evaluator later still: they rank by the heuristic, and "evaluator_ranked" pins the
# evaluator's ranking of the first request's grasps)
REQUESTS = {
    "ddim_guided": dict(
        num_grasps=100, top_k=20, seed=7, table={"guide": False}, ranking="heuristic"
    ),
    "ddpm": dict(
        num_grasps=50,
        top_k=10,
        seed=3,
        sampler={"method": "ddpm"},
        table={"guide": False},
        ranking="heuristic",
    ),
    "no_guidance_no_table": dict(
        num_grasps=64,
        top_k=64,
        seed=11,
        guidance={"enabled": False},
        table={"filter": False},
        ranking="heuristic",
    ),
    "evaluator_ranked": dict(num_grasps=100, top_k=20, seed=7, table={"guide": False}),
}


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as z:
        return dict(z)


@pytest.fixture(scope="module")
def pipeline():
    return GraspPipeline(ServiceSettings(denoiser_precision="fp32"))


@pytest.mark.parametrize("name", sorted(REQUESTS))
def test_the_shipped_model_gives_the_recorded_grasps(golden, pipeline, name):
    request = GraspRequest(
        points=golden["points_camera"].tolist(),
        camera_pose=golden["T_base_camera"].tolist(),
        **REQUESTS[name],
    )
    response = pipeline.run(request)
    c = response.counts
    counts = [c.sampled, c.rejected_table, c.rejected_collision, c.returned]
    assert counts == golden[f"{name}_counts"].tolist()
    np.testing.assert_array_equal(
        np.array([g.pose for g in response.grasps]), golden[f"{name}_poses"]
    )
    np.testing.assert_array_equal(
        np.array([g.score for g in response.grasps]), golden[f"{name}_scores"]
    )
