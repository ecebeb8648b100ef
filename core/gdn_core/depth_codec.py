"""A depth image and a mask as API v1 sends them (`depth` of a grasp request): the client's side
of `gdn_service.depth`, which decodes them. NumPy only; the PNG forms import Pillow when used.

Encodings: `png16_mm`, a 16-bit grayscale PNG of millimetres (0: no return); `f32_m`, raw
little-endian float32 metres, height × width row-major (0 or NaN: no return). Masks: a
single-channel PNG (nonzero = the object) or run lengths over the row-major pixels, background
first.
"""

from __future__ import annotations

import base64
import io

import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def encode_png16_mm(depth_m: np.ndarray) -> str:
    """(H, W) metres (0 or NaN: no return) → base64 of a 16-bit PNG of millimetres (rounded)."""
    from PIL import Image

    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0)
    if d.min() < 0 or d.max() * 1000.0 > 65535:
        raise ValueError("png16_mm holds depths in [0, 65.535] m")
    mm = np.round(d * 1000.0).astype(np.uint16)
    buffer = io.BytesIO()
    Image.fromarray(mm).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def encode_f32_m(depth_m: np.ndarray) -> str:
    """(H, W) metres → base64 of little-endian float32, row-major."""
    raw = np.ascontiguousarray(depth_m, dtype="<f4").tobytes()
    return base64.b64encode(raw).decode("ascii")


def encode_mask_png(mask: np.ndarray) -> str:
    """(H, W) bool → base64 of an 8-bit PNG (255 = object)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.where(np.asarray(mask, dtype=bool), 255, 0).astype(np.uint8)).save(
        buffer, format="PNG"
    )
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def mask_run_lengths(mask: np.ndarray) -> dict:
    """(H, W) bool → `{"counts": [...], "order": "row-major"}`, background first."""
    flat = np.asarray(mask, dtype=bool).ravel()
    edges = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate([[0], edges, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0, *counts]
    return {"counts": counts, "order": "row-major"}
