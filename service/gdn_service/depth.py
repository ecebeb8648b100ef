"""Depth-image input: a request's `depth` (image, intrinsics, optional mask) → the camera-frame
cloud of its valid pixels, which the pipeline then serves exactly as sent points
(`gdn_core.camera.depth_to_points`, row-major pixel order). InputError names the field.

Encodings: `png16_mm`, a 16-bit grayscale PNG of millimetres (0: no return); `f32_m`, raw
little-endian float32 metres, height × width row-major (0 or NaN: no return). Masks: a
single-channel PNG of the image's size (nonzero = the object) or run lengths over the row-major
pixels, background first (`schemas.RunLengthMask`). The encoders, the client's side, are
`gdn_core.depth_codec`'s (the SDK may not import the service), re-exported here.
"""

from __future__ import annotations

import io
import re
import warnings
from typing import NamedTuple

import numpy as np

from gdn_core.camera import Intrinsics, depth_to_points, pixels_to_points
from gdn_core.depth_codec import (  # noqa: F401  (the encoders' old home)
    PNG_SIGNATURE,
    encode_f32_m,
    encode_mask_png,
    encode_png16_mm,
    mask_run_lengths,
)
from gdn_service.input_error import InputError, decode_base64
from gdn_service.schemas import DepthInput, RunLengthMask
from gdn_service.settings import ServiceSettings

_DEPTH_MODES = ("I;16", "I;16L", "I;16B", "I")  # Pillow's modes of a 16-bit grayscale PNG


def depth_points(depth: DepthInput, settings: ServiceSettings) -> np.ndarray:
    """(n, 3) float64 camera-frame points of the valid pixels (inside the mask)."""
    return depth_clouds(depth, settings)[0]


class DepthClouds(NamedTuple):
    """A depth request's clouds: the object's points (n, 3) float64 (the valid pixels inside
    the mask but its flying pixels), the scene's (m, 3) (with depth.scene the valid pixels
    outside it, else None; None too when there are none), and how many flying pixels of the
    object were dropped, and how many valid pixels of the mask its erosion dropped."""

    points: np.ndarray
    scene: np.ndarray | None
    removed_edges: int = 0
    removed_eroded: int = 0


def flying_pixels(image: np.ndarray, valid: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) bool: the valid pixels whose depth lies between their two neighbours' along a row
    or a column, more than `jump` (m) from each (a reading that mixes a foreground and the
    background behind it, as stereo and time-of-flight cameras return at depth edges). A
    silhouette's own pixels are kept: their neighbour on the object's side is close."""
    z = np.where(valid, image, np.nan)
    padded = np.pad(z, 1, constant_values=np.nan)
    flying = np.zeros(z.shape, dtype=bool)
    for before, after in (
        (padded[1:-1, :-2], padded[1:-1, 2:]),  # left, right
        (padded[:-2, 1:-1], padded[2:, 1:-1]),  # up, down
    ):
        with np.errstate(invalid="ignore"):
            low, high = np.fmin(before, after), np.fmax(before, after)
            flying |= (z > low + jump) & (z < high - jump)
    return flying & valid


def erode(mask: np.ndarray, steps: int) -> np.ndarray:
    """(H, W) bool: `mask` shrunk by `steps` 4-neighbour erosions (a pixel stays when it and
    its four neighbours are in the mask; the image's border counts as outside)."""
    out = np.asarray(mask, dtype=bool)
    for _ in range(steps):
        padded = np.pad(out, 1, constant_values=False)
        out = out & padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    return out


def depth_clouds(
    depth: DepthInput,
    settings: ServiceSettings,
    edge_jump: float | None = None,
    erode_mask: int = 0,
) -> DepthClouds:
    """The request's clouds (`DepthClouds`); edge_jump: the object's flying pixels, those more
    than edge_jump (m) from both neighbours along a row or column (`flying_pixels`), are dropped
    (None: kept); erode_mask: the mask is first shrunk by that many pixels (`erode`; the scene,
    with depth.scene, stays the pixels outside the mask as sent)."""
    if depth.scene and depth.mask is None:
        raise InputError(
            "depth.scene", "needs depth.mask: the scene is the valid pixels outside it"
        )
    image, valid, intrinsics = _valid_image(depth, settings)
    scene, removed_eroded = None, 0
    if depth.mask is not None:
        mask = _mask(depth.mask, intrinsics)
        if depth.scene:
            scene = valid & ~mask
        if not mask.any():
            raise InputError("depth.mask", "no pixel of the object (the mask is all zero)")
        if erode_mask:
            inside = valid & mask
            mask = erode(mask, erode_mask)
            removed_eroded = int(inside.sum() - (valid & mask).sum())
            if not (valid & mask).any():
                raise InputError(
                    "cleaning.erode_mask",
                    f"{erode_mask} pixels of erosion leave no valid pixel of the mask",
                )
        valid &= mask
        if not valid.any():
            raise InputError("depth.image", "no valid pixel in the mask (all zero or invalid)")
    removed_edges = 0
    if edge_jump is not None:
        seen = np.isfinite(image) & (image > 0.0)  # the neighbours: any pixel with depth
        flying = flying_pixels(image, seen, edge_jump) & valid
        removed_edges = int(flying.sum())
        valid &= ~flying
    n = int(valid.sum())
    where = " in the mask" if depth.mask is not None else ""
    if n < settings.min_points:
        raise InputError(
            "depth.image", f"{n} valid pixels{where}, fewer than the minimum {settings.min_points}"
        )
    if n > settings.max_points:
        raise InputError(
            "depth.image",
            f"{n} valid pixels{where}, more than the maximum {settings.max_points} points: send "
            "the object's mask or a max_depth",
        )
    points = depth_to_points(np.where(valid, image, 0.0), intrinsics).astype(np.float64)
    if scene is None or not scene.any():
        return DepthClouds(points, None, removed_edges, removed_eroded)
    m = int(scene.sum())
    if m > settings.max_scene_points:
        raise InputError(
            "depth.scene",
            f"{m} valid pixels outside the mask, more than the maximum "
            f"{settings.max_scene_points} scene points: give a max_depth",
        )
    scene_points = depth_to_points(np.where(scene, image, 0.0), intrinsics).astype(np.float64)
    return DepthClouds(points, scene_points, removed_edges, removed_eroded)


def _valid_image(
    depth: DepthInput, settings: ServiceSettings
) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """The image (H, W) metres, its valid pixels (H, W) bool (finite, > 0, within max_depth;
    some, or InputError) and its intrinsics (within the settings' pixel limit)."""
    k = depth.intrinsics
    pixels = k.width * k.height
    if pixels > settings.max_depth_pixels:
        raise InputError(
            "depth.intrinsics",
            f"{k.width} × {k.height} = {pixels} pixels, more than the maximum "
            f"{settings.max_depth_pixels}",
        )
    intrinsics = Intrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
    image = _depth_image(depth, intrinsics)
    valid = np.isfinite(image) & (image > 0.0)
    if depth.max_depth is not None:
        valid &= image <= depth.max_depth
    if not valid.any():
        raise InputError("depth.image", "all pixels are zero or invalid: no depth to use")
    return image, valid, intrinsics


def depth_view(depth: DepthInput, settings: ServiceSettings) -> tuple[np.ndarray, np.ndarray]:
    """A mask-free request's whole view: every valid pixel's point (n, 3) float64, camera
    frame, row-major, and its (u, v) (n, 2); at most max_scene_points of them."""
    if depth.mask is not None:
        raise InputError("depth.mask", "send a mask or a target, not both")
    if depth.scene:
        raise InputError("depth.scene", "a target's scene is the rest of the view already")
    image, valid, intrinsics = _valid_image(depth, settings)
    n = int(valid.sum())
    if n > settings.max_scene_points:
        raise InputError(
            "depth.image",
            f"{n} valid pixels, more than the maximum {settings.max_scene_points} a target's "
            "view may hold: give a max_depth",
        )
    rows, cols = np.nonzero(valid)
    points = pixels_to_points(rows, cols, image[rows, cols], intrinsics).astype(np.float64)
    pixels = np.empty((len(rows), 2))
    pixels[:, 0], pixels[:, 1] = cols, rows
    return points, pixels


def _depth_image(depth: DepthInput, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) float64 metres."""
    raw = decode_base64(depth.image, "depth.image")
    w, h = intrinsics.width, intrinsics.height
    if depth.encoding == "f32_m":
        if len(raw) != 4 * w * h:
            raise InputError(
                "depth.image",
                f"{len(raw)} bytes, but a {w} × {h} float32 image (the intrinsics' size) is "
                f"{4 * w * h} bytes",
            )
        return np.frombuffer(raw, dtype="<f4").reshape(h, w).astype(np.float64)
    array = _png(raw, "depth.image", (w, h), "the intrinsics'")
    if array.dtype == np.uint8 or array.ndim != 2:
        raise InputError(
            "depth.image", "cannot decode: png16_mm needs a 16-bit grayscale PNG (millimetres)"
        )
    return array.astype(np.float64) / 1000.0


def _png(raw: bytes, field: str, size: tuple[int, int], whose: str) -> np.ndarray:
    """A PNG's pixels; its size (width, height) is checked from the header before decoding."""
    from PIL import Image

    if not raw.startswith(PNG_SIGNATURE):
        raise InputError(field, "cannot decode: not a PNG (no PNG signature)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(raw), formats=["PNG"])
            if image.size != size:
                raise InputError(
                    field,
                    f"{image.size[0]} × {image.size[1]} pixels, but {whose} size is "
                    f"{size[0]} × {size[1]}",
                )
            mode = image.mode
            image.load()
    except InputError:
        raise
    except Exception as exc:  # Pillow's many decoding errors (truncated, bad CRC, bomb, …)
        raise InputError(field, f"cannot decode the PNG: {_pillow_reason(exc)}") from None
    if field == "depth.image" and mode not in _DEPTH_MODES:
        raise InputError(
            field,
            f"cannot decode: png16_mm needs a 16-bit grayscale PNG (millimetres), got mode {mode}",
        )
    return np.asarray(image)


_OBJECT_REPR = re.compile(r"\s*<[^<>]* at 0x[0-9a-fA-F]+>")


def _pillow_reason(exc: Exception) -> str:
    """Pillow's message without the reprs it embeds (`<_io.BytesIO object at 0x…>`: a heap
    address is not the client's business)."""
    reason = _OBJECT_REPR.sub("", str(exc)).strip()
    return reason or type(exc).__name__


def _mask(mask: str | RunLengthMask, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) bool."""
    w, h = intrinsics.width, intrinsics.height
    if isinstance(mask, RunLengthMask):
        return run_lengths_to_mask(mask.counts, w, h)
    array = _png(decode_base64(mask, "depth.mask"), "depth.mask", (w, h), "the image's")
    if array.ndim != 2:
        raise InputError("depth.mask", f"must be a single-channel PNG, got shape {array.shape}")
    return array != 0


def run_lengths_to_mask(counts: list[int], width: int, height: int) -> np.ndarray:
    """(height, width) bool of run lengths (background first), or an InputError naming
    depth.mask.counts.

    Checked before anything is allocated, in Python's exact integers: no run longer than the
    image, no more runs than pixels + 1, then their sum (an int64 sum of huge counts wraps round
    to the image's size, and np.repeat would then write past its buffer).
    """
    pixels = width * height
    if len(counts) > pixels + 1:
        raise InputError(
            "depth.mask.counts", f"{len(counts)} runs, more than the image's {pixels} pixels + 1"
        )
    for i, count in enumerate(counts):
        if count < 0 or count > pixels:
            raise InputError(
                f"depth.mask.counts.{i}",
                f"{count} is not a run length of a {width} × {height} image (0 to {pixels})",
            )
    total = sum(counts)
    if total != pixels:
        raise InputError(
            "depth.mask.counts",
            f"the runs cover {total} pixels, the image has {width} × {height} = {pixels}",
        )
    runs = np.asarray(counts, dtype=np.int64)
    values = np.arange(len(runs)) % 2 == 1  # background, object, background, …
    return np.repeat(values, runs).reshape(height, width)
