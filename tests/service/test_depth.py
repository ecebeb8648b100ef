"""Depth-image input: a depth image rendered from the committed mug view, with its mask, gives
the grasps of its back-projected points (same seed), in both encodings and both mask forms; a
depth image the service cannot use is refused naming the field. The shipped model, in process."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from gdn_core.camera import Intrinsics, depth_to_points
from gdn_service.depth import encode_f32_m, encode_mask_png, encode_png16_mm, mask_run_lengths
from gdn_service.pipeline import GraspPipeline
from gdn_service.schemas import GraspRequest
from gdn_service.settings import ServiceSettings
from gdn_service.validate import InputError

K = Intrinsics.from_fov(40.0, 640, 480)
BACKGROUND = 1.5  # m: a wall behind the mug, outside its mask


@pytest.fixture(scope="module")
def pipeline():
    return GraspPipeline(ServiceSettings())


@pytest.fixture(scope="module")
def rendered(mug_view, zbuffer):
    """(depth (H, W) metres, mask (H, W) bool, T_base_camera): the mug's points z-buffered
    into the pixels they project to, a wall at BACKGROUND elsewhere."""
    points, T = mug_view
    depth, mask = zbuffer(points, K, BACKGROUND)
    return depth, mask, T


def _depth(image: str, encoding: str, mask=None, **k) -> dict:
    intrinsics = {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": 640, "height": 480}
    return {"image": image, "encoding": encoding, "intrinsics": {**intrinsics, **k},
            "mask": mask}  # fmt: skip


def _served(pipeline, T, **cloud):
    request = GraspRequest(camera_pose=T.tolist(), num_grasps=30, top_k=8, seed=4, **cloud)
    return pipeline.run(request).model_dump(exclude={"timings_ms"})


@pytest.mark.parametrize(("encoding", "mask_form"), [("f32_m", "png"), ("png16_mm", "runs")])
def test_a_depth_image_gives_the_grasps_of_its_points(pipeline, rendered, encoding, mask_form):
    depth, mask, T = rendered
    if encoding == "f32_m":
        image, sent = encode_f32_m(depth), depth.astype(np.float32).astype(np.float64)
    else:
        image, sent = encode_png16_mm(depth), np.rint(depth * 1000.0) / 1000.0
    mask_field = encode_mask_png(mask) if mask_form == "png" else mask_run_lengths(mask)
    by_depth = _served(pipeline, T, depth=_depth(image, encoding, mask_field))
    points = depth_to_points(np.where(mask, sent, 0.0), K).astype(np.float64)
    by_points = _served(pipeline, T, points=points.tolist())
    assert by_depth == by_points
    assert by_depth["counts"]["returned"] > 0


def test_max_depth_drops_the_background_like_a_mask(pipeline, rendered):
    depth, mask, T = rendered
    by_mask = _served(
        pipeline, T, depth=_depth(encode_f32_m(depth), "f32_m", mask_run_lengths(mask))
    )
    far = {**_depth(encode_f32_m(depth), "f32_m"), "max_depth": 1.0}
    assert _served(pipeline, T, depth=far) == by_mask


def _png(array: np.ndarray) -> str:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _cases(rendered):
    depth, mask, _ = rendered
    f32 = encode_f32_m(depth)
    runs = mask_run_lengths(mask)
    small = encode_f32_m(depth[:240, :320])
    speck = mask_run_lengths(np.pad(np.ones((3, 3), bool), [(0, 477), (0, 637)]))
    return [
        (_depth("bm90IGEgcG5n", "png16_mm"), "depth.image", "cannot decode: not a PNG"),
        (_depth(base64.b64encode(b"\x89PNG\r\n\x1a\n garbage").decode(), "png16_mm"),
         "depth.image", "cannot decode the PNG"),
        (_depth(_png(np.zeros((480, 640), np.uint8)), "png16_mm"), "depth.image", "16-bit"),
        (_depth(encode_png16_mm(depth[:240, :320]), "png16_mm"), "depth.image",
         "320 × 240 pixels, but the intrinsics' size is 640 × 480"),
        (_depth(small, "f32_m"), "depth.image", "bytes, but a 640 × 480 float32 image"),
        (_depth("abcde", "f32_m"), "depth.image", "not a multiple of 4"),
        (_depth(encode_f32_m(np.zeros((480, 640))), "f32_m"), "depth.image", "all pixels are zero"),
        (_depth(encode_f32_m(np.full((480, 640), np.nan)), "f32_m"), "depth.image",
         "all pixels are zero"),
        (_depth(encode_f32_m(np.where(mask, 0.0, depth)), "f32_m", runs), "depth.image",
         "no valid pixel in the mask"),
        (_depth(f32, "f32_m", encode_mask_png(mask[:240, :320])), "depth.mask",
         "320 × 240 pixels, but the image's size is 640 × 480"),
        (_depth(f32, "f32_m", encode_mask_png(np.zeros_like(mask))), "depth.mask", "all zero"),
        (_depth(f32, "f32_m", {"counts": [5, 5]}), "depth.mask.counts", "cover 10 pixels"),
        # huge runs whose int64 sum wraps round to the image's size (a segfault once)
        (_depth(f32, "f32_m", {"counts": [2**63 - 1, 2**63 - 1, 640 * 480 + 2]}),
         "depth.mask.counts.0", "not a run length of a 640 × 480 image"),
        (_depth(f32, "f32_m", {"counts": [10**30, 640 * 480]}), "depth.mask.counts.0",
         "not a run length"),
        (_depth(f32, "f32_m", {"counts": [0] * (640 * 480 + 2)}), "depth.mask.counts",
         "more than the image's 307200 pixels + 1"),
        (_depth(f32, "f32_m", _png(np.zeros((480, 640, 3), np.uint8))), "depth.mask",
         "single-channel"),
        (_depth(f32, "f32_m", speck), "depth.image",
         "9 valid pixels in the mask, fewer than the minimum 64"),
        (_depth(f32, "f32_m"), "depth.image", "more than the maximum 200000 points"),
        (_depth(f32, "f32_m", width=4000, height=4000), "depth.intrinsics",
         "more than the maximum"),
    ]  # fmt: skip


def test_bad_depth_images_are_refused_naming_the_field(pipeline, rendered):
    _, _, T = rendered
    for depth, field, reason in _cases(rendered):
        with pytest.raises(InputError) as refused:
            pipeline.check(GraspRequest(depth=depth, camera_pose=T.tolist()))
        got = refused.value
        assert got.field == field and reason in got.reason, (field, reason, str(got))


@pytest.mark.parametrize(
    ("intrinsics", "field"),
    [({"fx": 0.0}, "depth.intrinsics.fx"), ({"fy": -1.0}, "depth.intrinsics.fy"),
     ({"width": 0}, "depth.intrinsics.width"), ({"cx": float("nan")}, "depth.intrinsics.cx"),
     ({"fx": 1e-300}, "depth.intrinsics.fx"), ({"fy": 1e300}, "depth.intrinsics.fy"),
     ({"cy": 1e12}, "depth.intrinsics.cy")],
)  # fmt: skip
def test_bad_intrinsics_are_schema_errors_naming_the_field(intrinsics, field):
    from pydantic import ValidationError

    with pytest.raises(ValidationError) as refused:
        GraspRequest(depth=_depth("", "f32_m", **intrinsics))
    locs = {".".join(str(p) for p in e["loc"]) for e in refused.value.errors()}
    assert field in locs


def test_depth_and_points_together_are_refused(pipeline, rendered):
    depth, mask, _ = rendered
    request = GraspRequest(
        depth=_depth(encode_f32_m(depth), "f32_m", mask_run_lengths(mask)),
        points=[[0.0, 0.0, 1.0]] * 64,
    )
    with pytest.raises(InputError) as refused:
        pipeline.check(request)
    assert refused.value.field == "points" and "exactly one of" in refused.value.reason


def _naive_mask(counts: list[int], width: int, height: int) -> np.ndarray | None:
    """Run lengths drawn pixel by pixel (None: they do not cover the image exactly)."""
    if sum(counts) != width * height:
        return None
    pixels, value = [], False
    for count in counts:
        pixels += [value] * count
        value = not value
    return np.array(pixels, dtype=bool).reshape(height, width)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(
    width=st.integers(1, 12),
    height=st.integers(1, 12),
    counts=st.lists(
        st.one_of(st.integers(0, 40), st.sampled_from([2**63 - 1, 2**64, 10**30, -1])),
        max_size=30,
    ),
)
def test_run_lengths_match_a_naive_decoder_or_are_refused(width, height, counts):
    """Adversarial runs (huge, negative, too many, too few) against the pixel-by-pixel decoder:
    the same mask, or an InputError naming depth.mask.counts; never a crash or an overflow."""
    from gdn_service.depth import run_lengths_to_mask

    pixels = width * height
    plausible = len(counts) <= pixels + 1 and all(0 <= c <= pixels for c in counts)
    expected = _naive_mask(counts, width, height) if plausible else None
    if expected is None:
        with pytest.raises(InputError) as refused:
            run_lengths_to_mask(counts, width, height)
        assert refused.value.field.startswith("depth.mask.counts")
    else:
        np.testing.assert_array_equal(run_lengths_to_mask(counts, width, height), expected)


def test_a_garbage_mask_png_is_refused_without_internals(pipeline, rendered):
    from gdn_core.depth_codec import PNG_SIGNATURE

    depth, _, T = rendered
    garbage = base64.b64encode(PNG_SIGNATURE + b"\x00" * 64).decode()
    request = GraspRequest(
        depth=_depth(encode_f32_m(depth), "f32_m", garbage), camera_pose=T.tolist()
    )
    with pytest.raises(InputError) as refused:
        pipeline.check(request)
    assert refused.value.field == "depth.mask"
    assert "0x" not in refused.value.reason and "BytesIO" not in refused.value.reason


def test_run_lengths_round_trip():
    from gdn_service.depth import _mask
    from gdn_service.schemas import RunLengthMask

    rng = np.random.default_rng(0)
    for first in (False, True):
        mask = rng.random((7, 9)) < 0.4
        mask[0, 0] = first
        runs = RunLengthMask(**mask_run_lengths(mask))
        np.testing.assert_array_equal(_mask(runs, Intrinsics(1.0, 1.0, 4.0, 3.0, 9, 7)), mask)


def test_depth_scene_is_the_valid_pixels_outside_the_mask(pipeline, rendered):
    """depth.scene: true serves as scene_points of the pixels outside the mask would: here the
    wall and a patch beside the mug at its depth."""
    depth, mask, T = rendered
    depth = depth.copy()
    rows, cols = np.nonzero(mask)
    patch = (slice(rows.min(), rows.max()), slice(cols.max() + 2, cols.max() + 40))
    depth[patch] = np.median(depth[mask])
    image, runs = encode_f32_m(depth), mask_run_lengths(mask)
    by_depth = _served(pipeline, T, depth={**_depth(image, "f32_m", runs), "scene": True})
    sent = depth.astype(np.float32).astype(np.float64)
    points = depth_to_points(np.where(mask, sent, 0.0), K).astype(np.float64)
    scene = depth_to_points(np.where(mask, 0.0, sent), K).astype(np.float64)
    by_points = _served(pipeline, T, points=points.tolist(), scene_points=scene.tolist())
    assert by_depth == by_points
    checked = pipeline.check(
        GraspRequest(depth={**_depth(image, "f32_m", runs), "scene": True}, camera_pose=T.tolist())
    )
    assert len(checked.scene_camera) == mask.size - mask.sum()


def test_depth_scene_needs_a_mask_and_no_scene_points(pipeline, rendered):
    depth, mask, T = rendered
    image = encode_f32_m(depth)
    cases = [
        ({**_depth(image, "f32_m"), "scene": True}, {}, "depth.scene", "needs depth.mask"),
        ({**_depth(image, "f32_m", mask_run_lengths(mask)), "scene": True},
         {"scene_points": [[0.0, 0.0, 1.0]]}, "scene_points", "not both"),
    ]  # fmt: skip
    for d, extra, field, words in cases:
        with pytest.raises(InputError) as refused:
            pipeline.check(GraspRequest(depth=d, camera_pose=T.tolist(), **extra))
        assert refused.value.field == field and words in refused.value.reason
    few = GraspPipeline(ServiceSettings(max_scene_points=1000))
    with pytest.raises(InputError) as refused:
        d = {**_depth(image, "f32_m", mask_run_lengths(mask)), "scene": True}
        few.check(GraspRequest(depth=d, camera_pose=T.tolist()))
    assert refused.value.field == "depth.scene" and "give a max_depth" in refused.value.reason


def test_flying_pixels_lie_between_a_rim_and_the_background():
    """A box face in front of a wall: its own silhouette does not fly; a ring of pixels reading
    between the face and the wall (as a stereo camera mixes them) does."""
    from gdn_service.depth import flying_pixels

    depth = np.full((60, 80), 0.8)
    depth[20:40, 30:50] = 0.5
    assert not flying_pixels(depth, depth > 0, 0.01).any()
    mixed = depth.copy()
    mixed[19, 30:50] = mixed[40, 30:50] = 0.65
    mixed[20:40, 29] = mixed[20:40, 50] = 0.6
    flagged = flying_pixels(mixed, mixed > 0, 0.01)
    ring = np.zeros_like(flagged)
    ring[19, 30:50] = ring[40, 30:50] = ring[20:40, 29] = ring[20:40, 50] = True
    np.testing.assert_array_equal(flagged, ring)
    assert not flying_pixels(mixed, mixed > 0, 0.2).any()  # within the jump: kept


def test_a_depth_request_can_drop_its_flying_pixels(pipeline, rendered):
    """With cleaning.edges, the mask's pixels that `flying_pixels` flags are dropped and
    counted; off (the default), every valid pixel of the mask is served."""
    from gdn_service.depth import flying_pixels

    depth, mask, T = rendered
    rim = np.zeros_like(mask)
    for axis, shift in ((0, 1), (0, -1), (1, 1), (1, -1)):
        rim |= np.roll(mask, shift, axis=axis)
    rim &= ~mask
    mixed = depth.copy()
    mixed[rim] = 0.5 * (mixed[rim] + BACKGROUND) - 0.2  # between the rim and the wall
    grown = mask | rim
    image, sent_mask = encode_f32_m(mixed), encode_mask_png(grown)
    flagged = flying_pixels(mixed, mixed > 0, 0.01) & grown
    assert (
        flagged[rim].sum() > 50
    )  # (the mug's z-buffered view is sparse: few rim pixels have both)
    on = _served(pipeline, T, depth=_depth(image, "f32_m", sent_mask), cleaning={"edges": True})
    assert on["counts"]["removed_edge_points"] == int(flagged.sum())
    assert on["counts"]["cloud_points"] == int((grown & ~flagged).sum())
    off = _served(pipeline, T, depth=_depth(image, "f32_m", sent_mask))
    assert off["counts"]["removed_edge_points"] == 0
    assert off["counts"]["cloud_points"] == int(grown.sum())


def _naive_erosion(mask: np.ndarray, steps: int) -> np.ndarray:
    """A pixel survives a step when it and its 4 neighbours (inside the image) are in the
    mask: one pixel at a time."""
    out = mask.copy()
    h, w = mask.shape
    for _ in range(steps):
        prev = out.copy()
        for r in range(h):
            for c in range(w):
                near = [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]
                out[r, c] = prev[r, c] and all(
                    0 <= i < h and 0 <= j < w and prev[i, j] for i, j in near
                )
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_erosion_matches_a_naive_one(h, w, steps, seed):
    from gdn_service.depth import erode

    mask = np.random.default_rng(seed).random((h, w)) < 0.7
    np.testing.assert_array_equal(erode(mask, steps), _naive_erosion(mask, steps))


def test_a_grown_mask_eroded_serves_the_object_alone(pipeline, rendered):
    """A mask grown by two pixels onto the wall behind the mug (a segmenter's bleed), eroded by
    two (cleaning.erode_mask): the wall's pixels are gone and counted; too much erosion is a
    422 naming the option."""
    from gdn_service.depth import erode

    depth, mask, T = rendered
    grown = mask.copy()
    for _ in range(2):
        ring = np.zeros_like(grown)
        for axis, shift in ((0, 1), (0, -1), (1, 1), (1, -1)):
            ring |= np.roll(grown, shift, axis=axis)
        grown |= ring
    image, sent = encode_f32_m(depth), encode_mask_png(grown)
    bled = _served(pipeline, T, depth=_depth(image, "f32_m", sent), cleaning={"detached": False})
    assert bled["counts"]["cloud_points"] == int(grown.sum())
    eroded = _served(
        pipeline, T, depth=_depth(image, "f32_m", sent),
        cleaning={"detached": False, "erode_mask": 2},
    )  # fmt: skip
    kept = erode(grown, 2)
    assert eroded["counts"]["cloud_points"] == int(kept.sum())
    assert eroded["counts"]["removed_eroded_points"] == int(grown.sum() - kept.sum())
    assert eroded["counts"]["cloud_points"] < bled["counts"]["cloud_points"]
    request = GraspRequest(
        camera_pose=T.tolist(), num_grasps=8, top_k=8, depth=_depth(image, "f32_m", sent),
        cleaning={"erode_mask": 10},
    )  # fmt: skip
    tiny = np.zeros_like(mask)
    tiny[200:205, 300:305] = True
    request = request.model_copy(
        update={"depth": request.depth.model_copy(update={"mask": encode_mask_png(tiny)})}
    )
    with pytest.raises(InputError) as refused:
        pipeline.run(request)
    assert refused.value.field == "cleaning.erode_mask"
