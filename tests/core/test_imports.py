"""The core is what the torch-free service stands on: importing it must not pull in torch,
pybullet or trimesh (a subprocess, so other tests' imports do not hide a leak)."""

import subprocess
import sys

CORE_MODULES = [
    "gdn_core.so3",
    "gdn_core.igso3",
    "gdn_core.schedule",
    "gdn_core.diffusion",
    "gdn_core.gripper",
    "gdn_core.frames",
    "gdn_core.pointcloud",
    "gdn_core.pointnet_groups",
    "gdn_core.guidance",
    "gdn_core.grasp_codec",
    "gdn_core.diffusion_euclidean",
    "gdn_core.model_metadata",
    "gdn_core.camera",
    "gdn_core.depth_codec",
    "gdn_core.logistic",
    "gdn_inference.model",
    "gdn_inference.sampling",
    "gdn_inference.select",
]


def test_core_imports_without_torch_pybullet_or_trimesh():
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in CORE_MODULES)
        + "heavy = [m for m in ('torch', 'pybullet', 'trimesh') if m in sys.modules]\n"
        + "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
