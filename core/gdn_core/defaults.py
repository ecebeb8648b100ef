"""The service's defaults for what a request leaves out: one definition, read by the sampler
(`gdn_inference.sampling`), the guidance and the table (`gdn_core.guidance`, `gdn_core.table`)
and the request's schema (`gdn_service.schemas`). Plain numbers, no imports of the
implementation: the wire contract (and the SDK that builds it) stands without them.
"""

from __future__ import annotations

import math

# The sampler: DDIM(10) with each jump's full posterior noise (η = 1) at low temperature 0.5,
# guided (K = 3, M = 2): more successful grasps on the validation objects than deterministic DDIM,
# at the same EMD and with fewer collisions (MODEL.md). DDPM keeps the paper's α = 0.75.
# GDN-Euclidean samples DDIM deterministically only.
DDIM_STEPS = 10  # the paper's DDIM(10)
DDIM_ETA = 1.0
DDIM_TEMPERATURE = 0.5
DDPM_TEMPERATURE = 0.75

# Collision guidance: the paper's K = 3 extra steps at i = 0 and M = 2 inner steps per denoising
# step, each clipped to the paper's ablation bounds (3 cm, 5°).
GUIDANCE_EXTRA_STEPS = 3  # K
GUIDANCE_INNER_STEPS = 2  # M
GUIDANCE_MAX_TRANSLATION = 0.03  # m
GUIDANCE_MAX_ROTATION = math.radians(5.0)  # rad
GUIDANCE_MARGIN = 0.0  # m, bare points: see `gdn_inference.sampling.BARE_POINTS_STEP`

# Clearance the table cost keeps the gripper's hulls above the plane (m): as the service's
# default filter margin, so that a guided grasp passes the filter.
TABLE_MARGIN = 0.001

# The cleaning of a request's cloud (`gdn_inference.cleaning`). The table's band (m): a RealSense
# D435 at 0.65 m has 1.7 mm RMS (`gdn_sim.sensor`), so the table points that bleed into its mask
# lie below +3 mm but for a few, and a thin object lying flat (a pair of scissors) keeps all but
# ~1 % of its visible points above it. Detached parts: cells of 1 cm touching; parts of less
# than 5 % of the cloud dropped.
CLEANING_TABLE_BAND = 0.003
CLEANING_PART_SIZE = 0.01
CLEANING_MIN_PART_FRACTION = 0.05
# A depth image's flying pixels: more than 1 cm from both neighbours along a row or a column
# (several times a D435's axial noise at 1 m, far less than an object's rim to the table).
CLEANING_EDGE_JUMP = 0.01

# The learned evaluator's guidance (`gdn_inference.sampling.EvaluatorGuidance`, issue 32's lever
# 3), where the model folder has an evaluator: one step up its log P(success) at the loop's last
# guide call (the last of the K steps at i = 0), by forward differences, at most 5 mm and 5°.
# Tuned on the table-val objects (MODEL.md, "Evaluator guidance"): of 1 to 3 steps, central or
# forward differences, the cheapest costs ~7 ms a request and keeps most of the gain.
EVALUATOR_GUIDANCE_STEPS = 1
EVALUATOR_GUIDANCE_MAX_TRANSLATION = 0.005  # m
EVALUATOR_GUIDANCE_MAX_ROTATION = math.radians(5.0)  # rad
EVALUATOR_GUIDANCE_DIFFERENCES = "forward"
