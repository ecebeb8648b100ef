"""The logistic function, for calibrated scores (Platt scaling: σ(a · logit + b))."""

from __future__ import annotations

import numpy as np


def sigmoid(x: np.ndarray | float) -> np.ndarray:
    """σ(x) = 1 / (1 + e^−x) elementwise, in float64, as ½ (1 + tanh(x / 2)): the same function
    without an exponential to overflow, so any |x| gives a value in [0, 1] and no warning (to
    float64's absolute precision: exactly 0 or 1 once |x| passes about 37)."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=np.float64)))
