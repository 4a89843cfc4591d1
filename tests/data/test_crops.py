"""Crops (docs/method.md §8, Eq. (2)): hand-computed windows at corners and edges for both padding
modes, the crop side on frames of other sizes, and cache == fresh call."""

import numpy as np
import pytest
import torch

from cdr.data.crops import CropSpec, crop_frames, crop_resized, resize_frames, resize_uint8_two_pass
from cdr.data.readers import read_image_rgb

W, H = 621, 187  # working size at rfactor 2
HALF = 29  # ceil(0.3 * 187 / 2) = ceil(28.05)


def coordinate_frame() -> torch.Tensor:
    """A working-size frame whose pixel (r, c) holds r * 1000 + c + 1 (0 is "padding")."""
    r = torch.arange(H, dtype=torch.float64)[:, None]
    c = torch.arange(W, dtype=torch.float64)[None, :]
    return (r * 1000 + c + 1).expand(3, H, W)[None].clone()


def expected_axis(start: int, lo: int, hi: int) -> list[int]:
    """Source index per output position (-1: zero) for a window starting at `start` whose
    valid source range is [lo, hi)."""
    return [s if lo <= s < hi else -1 for s in range(start, start + 2 * HALF)]


def crop_one(box, padding, norm=(1242, 375)):
    out = crop_resized(coordinate_frame(), torch.tensor([box]), torch.zeros(1, dtype=torch.long),
                       torch.tensor([norm]), HALF, padding)
    return out[0, 0].numpy()


def decode(crop: np.ndarray):
    """Rows and columns of the source pixels per output position, -1 where zero."""
    rows = [int(v // 1000) if v else -1 for v in crop[:, :].max(1)]
    cols = [int(v % 1000) - 1 if v else -1 for v in crop.max(0)]
    return rows, cols


# Hand-computed windows. x0 = ceil((x1 + x2) * 621 / (2 * 1242)), y0 likewise with 187/375.
CASES = {
    # top-left corner box (0, 0, 10, 10): x0 = ceil(6210 / 2484) = ceil(2.5) = 3,
    # y0 = ceil(1870 / 750) = ceil(2.49) = 3.
    # clean: columns [3 - 29, 3 + 29) = [-26, 32): 26 zeros, then 0..31.
    # authors: clipped window [0, 32), Δ = 32, pad ceil(29 - 16) = 13 each side -> 13 zeros,
    # 0..31, 13 zeros (58 exactly).
    "top_left": ((0, 0, 10, 10), expected_axis(-26, 0, W), expected_axis(-26, 0, H),
                 expected_axis(-13, 0, 32), expected_axis(-13, 0, 32)),
    # right edge (1200, 100, 1242, 200): x0 = ceil(2442 * 621 / 2484) = ceil(610.5) = 611,
    # y0 = ceil(300 * 187 / 750) = ceil(74.8) = 75.
    # clean columns [582, 640): 582..620 then 19 zeros; rows [46, 104) all inside.
    # authors: [582, 621), Δ = 39, pad ceil(29 - 19.5) = 10: 10 zeros, 582..620, 9 zeros kept.
    "right_edge": ((1200, 100, 1242, 200), expected_axis(582, 0, W), expected_axis(46, 0, H),
                   expected_axis(572, 582, W), expected_axis(46, 0, H)),
    # bottom-right corner (1230, 360, 1242, 375): x0 = 2472 * 621 / 2484 = 618 exactly (no
    # ceil step), y0 = ceil(735 * 187 / 750) = ceil(183.26) = 184.
    # clean: columns [589, 647) -> 589..620 + 26 zeros; rows [155, 213) -> 155..186 + 26 zeros.
    # authors: columns [589, 621), Δ = 32, pad 13 -> 13 zeros, 589..620, 13 zeros;
    # rows [155, 187), Δ = 32, pad 13 likewise.
    "bottom_right": ((1230, 360, 1242, 375), expected_axis(589, 0, W), expected_axis(155, 0, H),
                     expected_axis(576, 589, W), expected_axis(142, 155, H)),
    # top edge, centred (600, 0, 642, 20): x0 = ceil(1242 * 621 / 2484) = ceil(310.5) = 311,
    # y0 = ceil(20 * 187 / 750) = ceil(4.99) = 5.
    # clean: columns [282, 340); rows [-24, 34) -> 24 zeros then 0..33.
    # authors: rows [0, 34), Δ = 34, pad ceil(29 - 17) = 12 -> 12 zeros, 0..33, 12 zeros.
    "top_edge": ((600, 0, 642, 20), expected_axis(282, 0, W), expected_axis(-24, 0, H),
                 expected_axis(282, 0, W), expected_axis(-12, 0, 34)),
    # left edge, odd clipped width (0, 150, 30, 200): x0 = ceil(30 * 621 / 2484) = ceil(7.5) = 8,
    # y0 = ceil(350 * 187 / 750) = ceil(87.27) = 88.
    # clean columns [-21, 37); authors: [0, 37), Δ = 37, pad ceil(29 - 18.5) = 11: 11 zeros,
    # 0..36, then 11 zeros of which 10 are kept (59 -> first 58).
    "left_edge": ((0, 150, 30, 200), expected_axis(-21, 0, W), expected_axis(59, 0, H),
                  expected_axis(-11, 0, 37), expected_axis(59, 0, H)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_windows_at_corners_and_edges(case):
    box, clean_cols, clean_rows, authors_cols, authors_rows = CASES[case]
    rows, cols = decode(crop_one(box, "clean"))
    assert cols == clean_cols and rows == clean_rows
    rows, cols = decode(crop_one(box, "authors"))
    assert cols == authors_cols and rows == authors_rows


def test_clean_crop_keeps_the_box_centre_at_the_crop_centre():
    # a box at the left border: its centre column x0 = 3 sits at crop column HALF
    crop = crop_one((0, 100, 10, 120), "clean")
    _, cols = decode(crop)
    assert cols[HALF] == 3


def test_box_normalisation_by_own_size_or_nominal():
    # a 1224-wide frame: the box centre column 612 maps to ceil(1224 * 621 / 2448) = 311 by
    # the frame's own size, and to ceil(1224 * 621 / 2484) = 306 by the nominal 1242 (authors)
    box = (600, 100, 624, 140)
    _, own = decode(crop_one(box, "clean", norm=(1224, 370)))
    _, nominal = decode(crop_one(box, "clean", norm=(1242, 375)))
    assert own[HALF] == 311 and nominal[HALF] == 306


def test_crop_side_for_every_frame_size(kitti_object_root):
    # frame 000000 is 1224x370: every frame is resized to 621x187 first, so the crop is 58 px
    img = read_image_rgb(kitti_object_root / "training" / "image_2" / "000000.png")
    assert img.shape[:2] == (370, 1224)
    frame = torch.from_numpy(img.transpose(2, 0, 1).copy())[None]
    boxes = torch.tensor([[713, 143, 811, 308], [0, 0, 40, 40]])
    for spec in (CropSpec(), CropSpec(padding="authors", box_norm="nominal")):
        crops = crop_frames(frame, boxes, torch.zeros(2, dtype=torch.long), spec)
        assert crops.shape == (2, 3, 58, 58) and crops.dtype == torch.uint8
    assert CropSpec(cfactor=0.5).side == 94  # 2 * ceil(0.5 * 187 / 2) = 2 * 47


def test_uint8_resize_is_pils_two_pass_arithmetic(kitti_object_root):
    # uint8 frames are resized as PIL does (horizontal pass rounded to 8 bits, then vertical);
    # the float emulation used on devices without a uint8 kernel agrees to within one level
    img = read_image_rgb(kitti_object_root / "training" / "image_2" / "000003.png")
    frame = torch.from_numpy(img).permute(2, 0, 1)[None]
    native = resize_frames(frame, (W, H))
    emulated = resize_uint8_two_pass(frame, (W, H))
    assert native.shape == (1, 3, H, W) and native.dtype == torch.uint8
    diff = (native.int() - emulated.int()).abs()
    assert diff.max() <= 1 and (diff > 0).float().mean() < 0.01
    # float frames in [0, 1] take one pass and stay in range
    as_float = resize_frames(frame.float() / 255, (W, H))
    assert as_float.dtype == torch.float32 and 0 <= as_float.min() and as_float.max() <= 1
    assert (as_float * 255 - native.float()).abs().mean() < 1.0


def test_crops_are_batched_over_frames():
    g = torch.Generator().manual_seed(1)
    frames = torch.randint(0, 256, (2, 3, 375, 1242), dtype=torch.uint8, generator=g)
    boxes = torch.tensor([[100, 100, 200, 200], [500, 50, 700, 300], [100, 100, 200, 200]])
    index = torch.tensor([0, 1, 1])
    both = crop_frames(frames, boxes, index, CropSpec())
    one = crop_frames(frames[1:], boxes[2:], torch.zeros(1, dtype=torch.long), CropSpec())
    assert torch.equal(both[2], one[0])
    assert not torch.equal(both[0], both[2])  # same box, other frame


def test_cfactor_is_bounded_to_the_frame():
    # issue 15: cfactor=10 wrote 481 MB of crops for 48 objects without a word; λc = 1 is a
    # crop as high as the working frame, 2 * ceil(1.0 * 187 / 2) = 188 px
    assert CropSpec(cfactor=1.0).side == 188
    for bad in (10.0, 1.01, 0.0, -0.3, float("nan")):
        with pytest.raises(ValueError, match=r"^cfactor: must be in \(0, 1\], got"):
            CropSpec(cfactor=bad)
