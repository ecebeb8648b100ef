"""Real depth cameras and real instance segmenters, as models of what they do to a perfect view.

A rendered view is a perfect depth image and a perfect instance mask. A robot's camera and
segmenter are neither, and every grasp figure measured on perfect views overstates what a user
gets. This module is the one definition of that gap, used wherever views are made (`gdn pick
--sensor`, `gdn data show --sensor`), in two parts:

- `DepthCamera`: an active-stereo camera's depth (Intel RealSense D400 series). Axial noise of
  RMS σ_z = z² · subpixel / (f_px · baseline) + floor (Grunnet-Jepsen, Sweetser, Woodfill,
  "Best-Known-Methods for Tuning Intel RealSense D400 Depth Cameras for Best Performance",
  Intel, 2018: the RMS depth error of a stereo camera at distance z, f_px the focal length in
  pixels, subpixel the disparity's RMS error in pixels, typically 0.08); depth quantised to whole
  disparity steps (1/32 px on the D400's vision processor: `disparity_step_px`); lateral jitter
  of the pixel a reading lands on; missing returns, at random and at grazing incidence; flying
  pixels on depth discontinuities (a reading between the foreground's depth and the
  background's, as stereo matching and the pixel's footprint mix the two).
- `Segmenter`: an instance mask grown or shrunk by a few pixels (so table and neighbour pixels
  bleed in, or the object's rim is lost), a ragged boundary, pieces of the object missing, and
  small false blobs elsewhere in the image.

Presets (`SENSORS`): "ideal" (nothing changes), "d435" (a RealSense D435 at 0.4–1.0 m with a
good learned segmenter: DATASET.md, "Sensor model", gives the figures and their sources), and
"harsh" (twice the noise, many flying pixels, a coarse segmenter).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from gdn_core.camera import Intrinsics, pixel_rays


@dataclass(frozen=True)
class DepthCamera:
    """What an active-stereo depth camera does to a perfect depth image (module docstring).

    baseline_m, subpixel_rms_px: the stereo pair's baseline and its disparity RMS error; the
        axial RMS σ_z = z² · subpixel / (f_px · baseline) + floor_m. 0 subpixel: no axial noise.
    disparity_step_px: the depth's quantisation in disparity (0: none).
    lateral_sigma_px: each reading lands on a pixel offset by N(0, σ²) per axis (rounded).
    dropout: probability that any pixel returns nothing.
    grazing_start_deg, grazing_full_deg: the probability of no return rises from 0 to 1 over
        this range of incidence (the angle between the ray and the surface normal).
    flying_pixels: probability that a pixel next to a depth jump larger than edge_jump_m
        returns a depth between its own and its neighbour's (uniformly).
    """

    baseline_m: float = 0.050
    subpixel_rms_px: float = 0.0
    floor_m: float = 0.0
    disparity_step_px: float = 0.0
    lateral_sigma_px: float = 0.0
    dropout: float = 0.0
    grazing_start_deg: float = 90.0
    grazing_full_deg: float = 90.0
    flying_pixels: float = 0.0
    edge_jump_m: float = 0.02

    def __post_init__(self) -> None:
        if self.baseline_m <= 0.0:
            raise ValueError(f"baseline_m must be > 0, got {self.baseline_m}")
        for name in ("subpixel_rms_px", "floor_m", "disparity_step_px", "lateral_sigma_px"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        for name in ("dropout", "flying_pixels"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.grazing_start_deg <= self.grazing_full_deg <= 90.0:
            raise ValueError(
                "need 0 ≤ grazing_start_deg ≤ grazing_full_deg ≤ 90, got "
                f"{self.grazing_start_deg}, {self.grazing_full_deg}"
            )

    def axial_rms(self, depth: np.ndarray, focal_px: float) -> np.ndarray:
        """σ_z (m) of a reading at depth z (m): z² · subpixel / (f_px · baseline) + floor."""
        z = np.asarray(depth, dtype=np.float64)
        return z**2 * self.subpixel_rms_px / (focal_px * self.baseline_m) + self.floor_m

    def quantise(self, depth: np.ndarray, focal_px: float) -> np.ndarray:
        """z on the camera's depth grid: the disparity f_px · baseline / z rounded to whole
        disparity steps (0 stays 0)."""
        z = np.asarray(depth, dtype=np.float64)
        if self.disparity_step_px == 0.0:
            return z
        fb = focal_px * self.baseline_m
        with np.errstate(divide="ignore"):
            steps = np.rint(fb / z / self.disparity_step_px)
            return np.where((z > 0) & (steps > 0), fb / (steps * self.disparity_step_px), 0.0)


@dataclass(frozen=True)
class Segmenter:
    """What an instance segmenter does to a perfect object mask (module docstring).

    grow_px: (low, high) the mask is grown by a whole number of pixels drawn from this range
        (negative: shrunk), a disc's radius, so the table and neighbours bleed in.
    ragged_px: the boundary's roughness: pixels within this distance of the grown boundary flip
        where a smooth random field (correlation ragged_px) says so.
    missing_pieces: discs of radius piece_px cut out of the object (a part the segmenter missed).
    false_blobs: discs of radius blob_px marked as the object elsewhere in the image.
    """

    grow_px: tuple[int, int] = (0, 0)
    ragged_px: float = 0.0
    missing_pieces: int = 0
    piece_px: float = 6.0
    false_blobs: int = 0
    blob_px: float = 3.0

    def __post_init__(self) -> None:
        low, high = self.grow_px
        if low > high:
            raise ValueError(f"grow_px must be (low, high) with low ≤ high, got {self.grow_px}")
        for name in ("ragged_px", "piece_px", "blob_px"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if self.missing_pieces < 0 or self.false_blobs < 0:
            raise ValueError("missing_pieces and false_blobs must be ≥ 0")


@dataclass(frozen=True)
class Sensor:
    """A camera and a segmenter: what a robot's perception hands the service."""

    name: str
    camera: DepthCamera = field(default_factory=DepthCamera)
    segmenter: Segmenter = field(default_factory=Segmenter)


# RealSense D435 (its datasheet: 50 mm baseline, 87° × 58° depth field of view; subpixel RMS
# 0.08 px, the whitepaper's typical figure; 1/32 px disparity steps): at the depth stream's
# 848 × 480 (f ≈ 447 px) 0.6 mm RMS at 0.4 m and 3.6 mm at 1 m; the noise is taken at the
# image's own focal length. A learned segmenter's mask within −1 … +2 px of the object's.
SENSORS: dict[str, Sensor] = {
    "ideal": Sensor("ideal"),
    "d435": Sensor(
        "d435",
        DepthCamera(
            subpixel_rms_px=0.08,
            floor_m=0.0005,
            disparity_step_px=1 / 32,
            lateral_sigma_px=0.5,
            dropout=0.01,
            grazing_start_deg=70.0,
            grazing_full_deg=85.0,
            flying_pixels=0.3,
        ),
        Segmenter(grow_px=(-1, 2), ragged_px=1.5),
    ),
    "harsh": Sensor(
        "harsh",
        DepthCamera(
            subpixel_rms_px=0.16,
            floor_m=0.001,
            disparity_step_px=1 / 16,
            lateral_sigma_px=0.8,
            dropout=0.03,
            grazing_start_deg=60.0,
            grazing_full_deg=80.0,
            flying_pixels=0.8,
        ),
        Segmenter(grow_px=(1, 4), ragged_px=3.0, missing_pieces=1, false_blobs=2),
    ),
}


def sensor_named(name: str) -> Sensor:
    """The preset `name` of SENSORS (ValueError naming the presets otherwise)."""
    if name not in SENSORS:
        raise ValueError(f"no sensor preset {name!r}: one of {sorted(SENSORS)}")
    return SENSORS[name]


def incidence_cosine(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) |cos| of the angle between each pixel's ray and the surface normal estimated
    from the depth image's neighbours (central differences of the back-projected points); 0
    where the pixel or a neighbour has no depth."""
    depth = np.asarray(depth, dtype=np.float64)
    points = pixel_rays(intrinsics) * depth[..., None]  # (H, W, 3)
    du = np.gradient(points, axis=1)
    dv = np.gradient(points, axis=0)
    normal = np.cross(du, dv)
    norm = np.linalg.norm(normal, axis=-1)
    ray = points / np.maximum(np.linalg.norm(points, axis=-1, keepdims=True), 1e-12)
    cos = np.abs((normal * ray).sum(axis=-1)) / np.maximum(norm, 1e-300)
    valid = depth > 0
    near_valid = ndimage.binary_erosion(valid, structure=np.ones((3, 3)), border_value=0)
    return np.where(near_valid & (norm > 0), np.clip(cos, 0.0, 1.0), 0.0)


def corrupt_depth(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    camera: DepthCamera,
    rng: np.random.Generator,
    cos_incidence: np.ndarray | None = None,
) -> np.ndarray:
    """A depth image (H, W) as `camera` would return it (module docstring; 0 = no return):
    1. flying pixels at depth jumps; 2. lateral jitter; 3. axial noise; 4. missing returns
    (random, grazing: at cos_incidence (H, W) where the renderer knows it, else as
    `incidence_cosine` estimates it from the image); 5. quantisation. The ideal camera returns
    the image unchanged."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    focal = float(intrinsics.fx)
    out = depth.copy()
    # 1. flying pixels: a pixel beside a jump reads a mix of its depth and its neighbour's
    if camera.flying_pixels > 0.0:
        out = _flying_pixels(out, camera, rng)
    # 2. lateral jitter: each reading lands on a nearby pixel
    if camera.lateral_sigma_px > 0.0:
        h, w = out.shape
        rows = np.arange(h)[:, None] + np.rint(rng.normal(0.0, camera.lateral_sigma_px, out.shape))
        cols = np.arange(w)[None, :] + np.rint(rng.normal(0.0, camera.lateral_sigma_px, out.shape))
        out = out[np.clip(rows, 0, h - 1).astype(int), np.clip(cols, 0, w - 1).astype(int)]
    valid = out > 0
    # 3. axial noise of RMS σ_z(z)
    sigma = camera.axial_rms(out, focal)
    if camera.subpixel_rms_px > 0.0 or camera.floor_m > 0.0:
        out = np.where(valid, out + rng.standard_normal(out.shape) * sigma, 0.0)
    # 4. missing returns: at random, and rising to all at grazing incidence
    drop = np.full(out.shape, camera.dropout)
    if camera.grazing_start_deg < 90.0:
        cos = incidence_cosine(depth, intrinsics) if cos_incidence is None else cos_incidence
        angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
        span = max(camera.grazing_full_deg - camera.grazing_start_deg, 1e-9)
        grazing = np.clip((angle - camera.grazing_start_deg) / span, 0.0, 1.0)
        drop = 1.0 - (1.0 - grazing) * (1.0 - drop)
    out = np.where(valid & (out > 0) & (rng.random(out.shape) >= drop), out, 0.0)
    # 5. whole disparity steps
    return camera.quantise(out, focal).astype(np.float32)


def _flying_pixels(depth: np.ndarray, camera: DepthCamera, rng: np.random.Generator) -> np.ndarray:
    """Pixels beside a jump > edge_jump_m to a 4-neighbour (both with depth) read, with
    probability flying_pixels, a uniform mix of their depth and the farthest-off neighbour's."""
    h, w = depth.shape
    padded = np.pad(depth, 1, mode="edge")
    neighbours = np.stack(
        [padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]], axis=0
    )
    gap = np.where((neighbours > 0) & (depth > 0), neighbours - depth, 0.0)
    pick = np.argmax(np.abs(gap), axis=0)
    other_gap = np.take_along_axis(gap, pick[None], axis=0)[0]
    edge = np.abs(other_gap) > camera.edge_jump_m
    flying = edge & (rng.random((h, w)) < camera.flying_pixels)
    mix = rng.random((h, w))
    return np.where(flying, depth + mix * other_gap, depth)


def _disc(radius: float) -> np.ndarray:
    r = int(np.ceil(radius))
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return x * x + y * y <= radius * radius


def segment(mask: np.ndarray, segmenter: Segmenter, rng: np.random.Generator) -> np.ndarray:
    """The object mask (H, W) bool as `segmenter` would return it (module docstring):
    1. grown or shrunk; 2. ragged near its boundary; 3. pieces missing; 4. false blobs."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got {mask.shape}")
    out = mask.copy()
    # 1. grow (dilate) or shrink (erode) by a whole number of pixels
    k = int(rng.integers(segmenter.grow_px[0], segmenter.grow_px[1] + 1))
    if k > 0:
        out = ndimage.binary_dilation(out, structure=_disc(k))
    elif k < 0:
        out = ndimage.binary_erosion(out, structure=_disc(-k), border_value=0)
    # 2. ragged: flip the pixels near the boundary where a smooth random field is high
    if segmenter.ragged_px > 0.0 and out.any():
        band = _disc(segmenter.ragged_px)
        near = ndimage.binary_dilation(out, structure=band) & ~ndimage.binary_erosion(
            out, structure=band, border_value=0
        )
        field_ = ndimage.gaussian_filter(rng.standard_normal(out.shape), segmenter.ragged_px)
        field_ /= max(float(field_[near].std()) if near.any() else 1.0, 1e-12)
        distance_in = ndimage.distance_transform_edt(out)
        distance_out = ndimage.distance_transform_edt(~out)
        signed = np.where(out, distance_in, -distance_out) / segmenter.ragged_px
        out = np.where(near, signed + field_ > 0.0, out)
    h, w = out.shape
    # 3. pieces of the object missing
    inside = np.flatnonzero(out)
    for _ in range(segmenter.missing_pieces if len(inside) else 0):
        centre = np.unravel_index(int(rng.choice(inside)), out.shape)
        out &= ~_stamp(out.shape, centre, segmenter.piece_px)
    # 4. false blobs where there is no object
    outside = np.flatnonzero(~mask)
    for _ in range(segmenter.false_blobs if len(outside) else 0):
        centre = np.unravel_index(int(rng.choice(outside)), (h, w))
        out |= _stamp(out.shape, centre, segmenter.blob_px) & ~mask
    return out


def _stamp(shape: tuple[int, int], centre: tuple[int, int], radius: float) -> np.ndarray:
    """(H, W) bool: a disc of radius (px) at centre (row, column), clipped to the image."""
    rows, cols = np.ogrid[: shape[0], : shape[1]]
    return (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2 <= radius * radius


def observe(
    depth: np.ndarray,
    mask: np.ndarray,
    intrinsics: Intrinsics,
    sensor: Sensor,
    rng: np.random.Generator,
    cos_incidence: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A perfect view (depth (H, W) m, 0 = none; the object's mask (H, W)) as `sensor` sees
    it: (the noisy depth (H, W) float32, the segmenter's mask (H, W) bool). The object's cloud
    is `gdn_core.camera.depth_to_points(np.where(mask, depth, 0), intrinsics)`. cos_incidence
    (H, W): the rendered surfaces' exact |cos| of incidence, where the renderer knows it."""
    noisy = corrupt_depth(depth, intrinsics, sensor.camera, rng, cos_incidence)
    return noisy, segment(mask, sensor.segmenter, rng)
