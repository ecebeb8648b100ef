"""Fixtures of the core tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest


def _random_poses(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(*shape, 3, 3)))
    q *= np.sign(np.linalg.det(q))[..., None, None]  # proper rotations
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = q, rng.normal(size=(*shape, 3)), 1.0
    return T


@pytest.fixture
def random_poses() -> Callable[[np.random.Generator, tuple[int, ...]], np.ndarray]:
    """random_poses(rng, shape) → (*shape, 4, 4) rigid transforms, rotations Haar-ish (QR)."""
    return _random_poses
