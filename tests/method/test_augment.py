"""Augmentation: each deterministic op against torchvision's golden outputs, the pipeline's
composition and masking, and the random draws' frequencies and distributions."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from cdr.classes import MAJORITY_CLASS
from cdr.method.augment import (
    AugmentParams,
    adjust_brightness,
    adjust_contrast,
    adjust_hue,
    adjust_saturation,
    adjust_sharpness,
    apply_augment,
    augment_batch,
    augment_generator,
    augmentation_eligible,
    draw_augment_params,
    gaussian_blur,
)

OPS = {
    "brightness": adjust_brightness,
    "contrast": adjust_contrast,
    "saturation": adjust_saturation,
    "hue": adjust_hue,
    "blur_sigma": gaussian_blur,
    "sharpness": adjust_sharpness,
}
GOLDEN_CASES = ["brightness_0.7", "brightness_1.35", "contrast_0.65", "contrast_1.3",
                "saturation_0.6", "saturation_1.4", "hue_0.17", "hue_-0.2", "blur_sigma_0.1",
                "blur_sigma_1.2", "blur_sigma_2.0", "sharpness_0.7"]


@pytest.fixture(scope="module")
def golden(golden_dir):
    return dict(np.load(golden_dir / "augment_torchvision.npz"))


@pytest.mark.parametrize("case", GOLDEN_CASES)
def test_op_matches_torchvision(golden, case):
    name, value = case.rsplit("_", 1)
    got = OPS[name](torch.from_numpy(golden["input"]), float(value)).numpy()
    # HSV round trips divide by small chroma: torchvision itself is only that close to itself
    np.testing.assert_allclose(got, golden[case], atol=1e-4 if name == "hue" else 1e-5, rtol=0)


@pytest.mark.parametrize("name, values", [("brightness", ("0.7", "1.35")),
                                          ("hue", ("0.17", "-0.2")),
                                          ("blur_sigma", ("0.1", "2.0"))])
def test_per_sample_parameters(golden, name, values):
    # images 0, 2 get the first value, 1, 3 the second: each row must match its own case
    per_sample = torch.tensor([float(values[i % 2]) for i in range(4)])
    got = OPS[name](torch.from_numpy(golden["input"]), per_sample).numpy()
    for i in range(4):
        expected = golden[f"{name}_{values[i % 2]}"][i]
        np.testing.assert_allclose(got[i], expected, atol=1e-4 if name == "hue" else 1e-5)


@pytest.mark.parametrize("name", sorted(OPS))
def test_ops_refuse_integer_images(name):
    # a uint8 image would make the factor an integer (0 or 1) and the blends wrap: refused
    crops = torch.randint(0, 256, (2, 3, 8, 8), dtype=torch.uint8)
    function = OPS[name]
    with pytest.raises(TypeError, match=rf"^{function.__name__}: needs float images .* "
                                        r"got torch\.uint8"):
        function(crops, 1.2 if name != "hue" else 0.1)
    with pytest.raises(TypeError, match=r"^apply_augment: needs float images"):
        apply_augment(crops, fixed_params(2, [0, 1, 2, 3], True, [True, False]))


def fixed_params(n: int, order: list[int], sharpen: bool, apply: list[bool]) -> AugmentParams:
    return AugmentParams(
        apply=torch.tensor(apply), jitter_order=torch.tensor([order] * n),
        brightness=torch.full((n,), 1.3), contrast=torch.full((n,), 0.7),
        saturation=torch.full((n,), 1.2), hue=torch.full((n,), 0.1),
        blur_sigma=torch.full((n,), 0.8), sharpen=torch.full((n,), sharpen))


def test_apply_augment_composes_in_the_drawn_order(golden):
    img = torch.from_numpy(golden["input"])
    order = [3, 0, 2, 1]  # hue, brightness, saturation, contrast
    params = fixed_params(4, order, sharpen=True, apply=[True, False, True, False])
    got = apply_augment(img, params)
    # by hand: the four jitter ops in that order, then the blur, then sharpness 0.7
    expected = img[[0, 2]]
    expected = adjust_hue(expected, 0.1)
    expected = adjust_brightness(expected, 1.3)
    expected = adjust_saturation(expected, 1.2)
    expected = adjust_contrast(expected, 0.7)
    expected = adjust_sharpness(gaussian_blur(expected, 0.8), 0.7)
    torch.testing.assert_close(got[[0, 2]], expected)
    assert torch.equal(got[[1, 3]], img[[1, 3]])  # not applied: untouched, bit for bit
    # the order matters, so a pipeline that ignored it would fail here
    other = apply_augment(img, fixed_params(4, [0, 1, 2, 3], True, [True] * 4))
    assert (other[0] - got[0]).abs().max() > 1e-3
    # without the sharpness coin the result is the blurred jitter
    no_sharpen = apply_augment(img, fixed_params(4, order, False, [True] * 4))
    assert not torch.allclose(no_sharpen[0], got[0])


def test_augment_batch_changes_only_eligible_rows():
    g = torch.Generator().manual_seed(0)
    crops = torch.randint(0, 256, (64, 3, 58, 58), generator=g, dtype=torch.uint8)
    cls = torch.tensor([MAJORITY_CLASS, 0, 1, 6] * 16)
    eligible = augmentation_eligible(cls, training=True)
    out = augment_batch(crops, eligible, augment_generator(7, 0, 0))
    unit = crops.float() / 255
    changed = (out != unit).flatten(1).any(1)
    assert not changed[cls == MAJORITY_CLASS].any()  # cars are never changed
    # about half the minority rows are augmented (RandomApply p = 0.5): 48 rows, not 0 or all
    assert 10 < changed[eligible].sum() < 38
    assert out.dtype == torch.float32 and out.min() >= 0 and out.max() <= 1
    # validation and test: nothing is eligible, nothing changes
    valid = augment_batch(crops, augmentation_eligible(cls, training=False),
                          augment_generator(7, 0, 0))
    assert torch.equal(valid, unit)


def test_same_seed_same_batches():
    crops = torch.rand(32, 3, 58, 58, generator=torch.Generator().manual_seed(1))
    eligible = torch.ones(32, dtype=torch.bool)
    first = augment_batch(crops, eligible, augment_generator(5, 3, 2))
    again = augment_batch(crops, eligible, augment_generator(5, 3, 2))
    assert torch.equal(first, again)
    for other in [(5, 4, 2), (5, 3, 3), (6, 3, 2)]:  # another epoch, batch or seed re-draws
        assert not torch.equal(first, augment_batch(crops, eligible, augment_generator(*other)))


def test_draws_follow_the_transforms():
    stats = pytest.importorskip("scipy.stats")
    n = 100_000
    p = draw_augment_params(n, augment_generator(0, 0, 0))
    four_sigma = 4 * np.sqrt(0.25 / n)
    assert abs(p.apply.float().mean().item() - 0.5) < four_sigma  # RandomApply(p=0.5)
    # RandomAdjustSharpness(p=0.5) inside RandomApply: a quarter of all samples
    assert abs((p.apply & p.sharpen).float().mean().item() - 0.25) < 4 * np.sqrt(0.1875 / n)
    orders = {tuple(row) for row in p.jitter_order.tolist()}
    assert orders == set(itertools.permutations(range(4)))  # all 24 ColorJitter orders
    counts = np.unique(p.jitter_order.numpy(), axis=0, return_counts=True)[1]
    assert stats.chisquare(counts).pvalue > 1e-3  # and about equally often
    uniform = {"brightness": (0.6, 1.4), "contrast": (0.6, 1.4), "saturation": (0.6, 1.4),
               "hue": (-0.2, 0.2), "blur_sigma": (0.1, 2.0)}
    for name, (low, high) in uniform.items():
        values = getattr(p, name).numpy()
        assert low <= values.min() and values.max() <= high
        assert stats.kstest(values, "uniform", args=(low, high - low)).pvalue > 1e-3, name
