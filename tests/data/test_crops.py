"""Crops (docs/method.md §8, Eq. (2)): hand-computed windows at corners and edges for both padding
modes, the crop side on frames of other sizes, and cache == fresh call."""

from pathlib import Path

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


def test_uint8_resize_native_and_float_emulation_agree(kitti_object_root):
    # uint8 frames are resized in PIL's two passes (horizontal rounded to 8 bits, then vertical;
    # against Pillow itself: test_uint8_resize_is_within_one_level_of_pillow); the float
    # emulation used on devices without a uint8 kernel agrees to within one level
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


# ---- the box centre: exact integers [clean] or the authors' float32 arithmetic --------------

def authors_float32_centre(near: np.ndarray, far: np.ndarray, norm: int, work: int) -> np.ndarray:
    """The authors' CDRDataset.__init__, written independently in NumPy float32: the box
    normalised (x1n = x1 / 1242, wn = (x2 - x1) / 1242), then ceil((x1n + wn * 0.5) * 621)."""
    f32 = np.float32
    x1n = near.astype(f32) / f32(norm)
    wn = (far - near).astype(f32) / f32(norm)
    return np.ceil((x1n + wn * f32(0.5)) * f32(work)).astype(np.int64)


def exact_centre(near: np.ndarray, far: np.ndarray, norm: int, work: int) -> np.ndarray:
    """ceil((x1 + x2) · work / (2 · norm)) in integers."""
    return -((-(near + far) * work) // (2 * norm))


def centre_columns(boxes: np.ndarray, centre: str, padding: str = "clean") -> np.ndarray:
    """The source column at each crop's centre column (half = 1: the window is [x0 - 1, x0 + 1),
    position 1 is x0 where the window is not clipped), -1 where that is outside the grid."""
    frame = torch.arange(1, W + 1, dtype=torch.int32).expand(1, 3, H, W)
    crops = crop_resized(frame, torch.from_numpy(boxes), torch.zeros(len(boxes), dtype=torch.long),
                         torch.tensor([[1242, 375]]).expand(len(boxes), 2), 1, padding, centre)
    return crops[:, 0, 1, 1].numpy().astype(np.int64) - 1


def every_box_along_x() -> np.ndarray:
    """Every integer box x1 < x2 <= 1242 on a nominal frame (771 903), rows 100..200."""
    near, far = np.triu_indices(1243, 1)
    return np.stack([near, np.full_like(near, 100), far, np.full_like(near, 200)], 1)


def test_authors_centre_is_the_float32_arithmetic_for_every_box():
    boxes = every_box_along_x()
    near, far = boxes[:, 0], boxes[:, 2]
    float32, exact = authors_float32_centre(near, far, 1242, W), exact_centre(near, far, 1242, W)
    differ = float32 != exact
    # float32 lands just above the integer where x1 + x2 = 4k: one column right, never left
    assert differ.sum() == 23161
    assert ((near + far)[differ] % 4 == 0).all() and (float32[differ] == exact[differ] + 1).all()
    # the crops' centre columns (x0 = 621, right of the grid, reads as a zero)
    assert np.array_equal(centre_columns(boxes, "float32"), np.where(float32 < W, float32, -1))
    assert np.array_equal(centre_columns(boxes, "exact"), np.where(exact < W, exact, -1))
    # rows (375 -> 187): x1 + x2 = 750 is the only integer centre, and float32 keeps it
    near, far = np.triu_indices(376, 1)
    assert np.array_equal(authors_float32_centre(near, far, 375, H),
                          exact_centre(near, far, 375, H))


#: real label boxes (ceil'd) where the two arithmetics disagree: frame 000010's car at
#: x1 + x2 = 1680 (exact centre 420, float32 420.00003) and frame 000019's at 1688 (422)
REAL_FLOAT32_BOXES = {"000010": (801, 179, 879, 231), "000019": (743, 185, 945, 322)}


@pytest.mark.parametrize("frame_name", sorted(REAL_FLOAT32_BOXES))
def test_authors_crop_of_a_real_box_sits_one_column_right(kitti_object_root, frame_name):
    img = read_image_rgb(kitti_object_root / "training" / "image_2" / f"{frame_name}.png")
    frame = torch.from_numpy(img).permute(2, 0, 1)[None].contiguous()
    box = REAL_FLOAT32_BOXES[frame_name]
    boxes, index = torch.tensor([box]), torch.zeros(1, dtype=torch.long)
    authors = CropSpec(padding="authors", box_norm="nominal", centre="float32")
    exact = CropSpec(padding="authors", box_norm="nominal", centre="exact")
    shifted, unshifted = (crop_frames(frame, boxes, index, s)[0] for s in (authors, exact))
    assert torch.equal(shifted[..., :-1], unshifted[..., 1:])
    assert not torch.equal(shifted, unshifted)
    expected = authors_float32_centre(np.array([box[0]]), np.array([box[2]]), 1242, W)
    assert centre_columns(np.array([box]), "float32", "authors")[0] == expected[0]
    assert expected[0] == (box[0] + box[2]) // 4 + 1  # the exact centre is (x1 + x2) / 4


def test_centre_enters_the_cache_key_only_when_float32():
    # the keys of caches made before the switch (exact centre) stay as they were
    assert CropSpec().as_dict() == {"cfactor": 0.3, "rfactor": 2.0, "filter": "bicubic_aa",
                                    "padding": "clean", "box_norm": "frame",
                                    "crop_code_version": 1}
    authors = CropSpec(padding="authors", box_norm="nominal", centre="float32")
    assert authors.as_dict()["centre"] == "float32"
    assert CropSpec(**{k: v for k, v in authors.as_dict().items() if k != "crop_code_version"}
                    ) == authors
    with pytest.raises(ValueError, match="^centre: must be one of"):
        CropSpec(centre="float64")


# ---- uint8 resize against Pillow ------------------------------------------------------------

#: Pillow's `Image.resize((201, 60))` (bicubic, its default) of `pillow_test_image()`, made once
#: in a throwaway venv with Pillow 13.0.0 (the version is stored beside the values)
PILLOW_GOLDEN = Path(__file__).resolve().parent / "golden" / "pillow_resize.npz"


def pillow_test_image() -> np.ndarray:
    """A (121, 402, 3) uint8 image of integer-hash noise: every rounding case of the filter."""
    i = np.arange(121, dtype=np.int64)[:, None, None]
    j = np.arange(402, dtype=np.int64)[None, :, None]
    c = np.arange(3, dtype=np.int64)[None, None, :]
    return (((i * 7919 + j * 104729 + c * 1299709) ** 2 // 97) % 256).astype(np.uint8)


def test_uint8_resize_is_within_one_level_of_pillow():
    golden = np.load(PILLOW_GOLDEN)
    pillow = golden["pillow"].astype(np.int64)
    frame = torch.from_numpy(pillow_test_image()).permute(2, 0, 1)[None].contiguous()
    native = resize_frames(frame, (201, 60))[0].permute(1, 2, 0).numpy().astype(np.int64)
    emulated = resize_uint8_two_pass(frame, (201, 60))[0].permute(1, 2, 0).numpy()
    # the stated bounds (resize_frames): not bit-exact, within one level (native kernel) and
    # two levels (float32 emulation) on a small share of values
    for ours, levels in ((native, 1), (emulated.astype(np.int64), 2)):
        diff = np.abs(ours - pillow)
        assert diff.max() <= levels and 0 < (diff > 0).mean() < 0.005


def test_cfactor_is_bounded_to_the_frame():
    # cfactor=10 once wrote 481 MB of crops for 48 objects without a word; λc = 1 is a
    # crop as high as the working frame, 2 * ceil(1.0 * 187 / 2) = 188 px
    assert CropSpec(cfactor=1.0).side == 188
    for bad in (10.0, 1.01, 0.0, -0.3, float("nan")):
        with pytest.raises(ValueError, match=r"^cfactor: must be in \(0, 1\], got"):
            CropSpec(cfactor=bad)
