"""SSIM: Wang et al. against scikit-image's golden values, Monodepth2's dissimilarity against
its layer written out with pooling, and the chunked pairwise scoring against single pairs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from cdr.method.ssim import md2_dissimilarity, pairwise_scores, ssim_wang


def monodepth2_ssim_loss(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Monodepth2's `layers.SSIM` as it is written there (reflection pad 1, 3×3 mean pools,
    clamp((1 − SSIM)/2, 0, 1)), reduced as the authors do: mean over channels and pixels."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x ** 2, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y ** 2, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    n = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    d = (mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2)
    return torch.clamp((1 - n / d) / 2, 0, 1).flatten(1).mean(1)


@pytest.fixture(scope="module")
def golden(golden_dir):
    data = np.load(golden_dir / "ssim_skimage.npz")
    return torch.from_numpy(data["a"]), torch.from_numpy(data["b"]), data["ssim"]


def test_wang_matches_scikit_image(golden):
    a, b, expected = golden
    got = ssim_wang(a, b).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
    assert got[0] == pytest.approx(1.0, abs=1e-6)  # pair 0 is an image with itself


def test_md2_matches_monodepth2_layer(golden):
    a, b, _ = golden
    got = md2_dissimilarity(a, b)
    np.testing.assert_allclose(got.numpy(), monodepth2_ssim_loss(a, b).numpy(), atol=1e-6)
    assert got[0] == pytest.approx(0.0, abs=1e-6)
    assert (got[1:] > 0.01).all()


@pytest.mark.parametrize("position_chunk", [1, 7])
@pytest.mark.parametrize("kind, single", [("wang", ssim_wang), ("md2", md2_dissimilarity)])
def test_pairwise_equals_single_pairs(kind, single, position_chunk):
    g = torch.Generator().manual_seed(3)
    cars = torch.randint(0, 256, (5, 3, 20, 24), generator=g, dtype=torch.uint8)
    minority = torch.randint(0, 256, (7, 3, 20, 24), generator=g, dtype=torch.uint8)
    # chunk sizes that do not divide the counts (nor the positions of a row: 3 × 14 or 3 × 24)
    got = pairwise_scores(cars, minority, kind, a_chunk=2, b_chunk=3,
                          position_chunk=position_chunk)
    assert got.shape == (5, 7)
    for i in range(5):
        expected = single(cars[i:i + 1].float().expand(7, -1, -1, -1) / 255,
                          minority.float() / 255)
        np.testing.assert_allclose(got[i].numpy(), expected.numpy(), atol=1e-6)
    # uint8 NumPy input (the crop cache) gives the same scores as tensors
    from_numpy = pairwise_scores(cars.numpy(), minority.numpy(), kind, a_chunk=4, b_chunk=8)
    np.testing.assert_allclose(from_numpy.numpy(), got.numpy(), atol=1e-6)


def test_wang_needs_an_11_pixel_window():
    with pytest.raises(ValueError, match="at least 11"):
        ssim_wang(torch.rand(1, 3, 10, 10), torch.rand(1, 3, 10, 10))
