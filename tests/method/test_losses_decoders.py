"""Decoders, losses and class weights on hand-computed cases (docs/method.md §13 and
"Losses")."""

import math

import numpy as np
import pytest
import torch

from cdr.method.losses import effective_number_weights, sigma_metres, weighted_mse, wkld
from cdr.models.decoders import BaseDecoder, DecoderError, DummyDecoder

t = torch.tensor


def test_base_decoder_eq3():
    a = t([[1.6, 0.0, 1.5, 0.0], [1.6, 0.25, 1.5, -0.2]])
    w, h = t([0.05, 0.05]), t([0.1, 0.1])
    fx, fy = t([0.58, 0.58]), t([1.92, 1.92])
    d = BaseDecoder()(a, w, h, fx, fy)
    # 1/2 (0.58·1.6/0.05 + 1.92·1.5/0.1) = 1/2 (18.56 + 28.8) = 23.68
    # 1/2 (0.58·1.6/(0.05·1.25) + 1.92·1.5/(0.1·0.8)) = 1/2 (14.848 + 36) = 25.424
    torch.testing.assert_close(d, t([23.68, 25.424]))


def test_dummy_decoder_is_a1():
    a = t([[12.5], [40.0]])
    ones = torch.ones(2)
    torch.testing.assert_close(DummyDecoder()(a, ones, ones, ones, ones), t([12.5, 40.0]))


def test_decoder_refuses_undefined_inputs():
    a = t([[1.0, 0.0, 1.0, 0.0]])
    one = t([1.0])
    with pytest.raises(DecoderError, match="zero width or height"):
        BaseDecoder()(a, t([0.0]), one, one, one)
    with pytest.raises(DecoderError, match="1 \\+ a2 or 1 \\+ a4 = 0"):
        BaseDecoder()(t([[1.0, -1.0, 1.0, 0.0]]), one, one, one, one)


def test_weighted_mse():
    pred, target, weights = t([48.0, 208.0]), t([8.0, 8.0]), t([2.0, 0.5])
    # e = 0.5 and 2.5: (2 · 0.25 + 0.5 · 6.25) / 2 = 1.8125
    assert weighted_mse(pred, target, None, weights).item() == pytest.approx(1.8125)


def test_wkld_both_branches():
    pred, target = t([48.0, 208.0]), t([8.0, 8.0])
    alpha, weights = t([0.2, -0.4]), t([2.0, 0.5])
    # |e| = 0.5 <= 1: exp(-0.2) · 0.25 / 2 + 0.1 = 0.2023413441
    # |e| = 2.5 > 1: exp(0.4) · (2.5 - 0.5) - 0.2 = 2.7836493953
    small = math.exp(-0.2) * 0.125 + 0.1
    large = math.exp(0.4) * 2.0 - 0.2
    assert small == pytest.approx(0.2023413441) and large == pytest.approx(2.7836493953)
    assert wkld(pred, target, alpha, weights).item() == pytest.approx((2 * small + 0.5 * large) / 2)
    # |e| = 1 exactly belongs to the quadratic branch: exp(0)·1/2 + 0 = 0.5
    assert wkld(t([88.0]), t([8.0]), t([0.0]), t([1.0])).item() == pytest.approx(0.5)


def test_wkld_is_minimised_at_the_true_log_variance():
    # for a fixed error e, d/dα [exp(-α) e²/2 + α/2] = 0 at α = log(e²): σ = d_max·|e|
    e = 0.1
    alphas = torch.linspace(-8, 0, 801)
    losses = torch.stack([wkld(t([8.0 + 80 * e]), t([8.0]), a[None], t([1.0])) for a in alphas])
    best = alphas[losses.argmin()]
    assert best.item() == pytest.approx(math.log(e * e), abs=0.02)
    assert sigma_metres(best).item() == pytest.approx(8.0, rel=0.01)


def test_class_weights_beta_zero_gives_ones_for_present_classes():
    w = effective_number_weights([5, 0, 100, 0, 0, 3, 10], beta=0.0)
    np.testing.assert_allclose(w, [1, 0, 1, 0, 0, 1, 1])


def test_class_weights_by_hand():
    # β = 0.99, n = 10 and 100: raw (1-β)/(1-β^n) = 0.01/0.0956179 = 0.1045829 and
    # 0.01/0.6339677 = 0.0157737; rescaled to sum to 2 (two present classes)
    w = effective_number_weights([0, 10, 100, 0, 0, 0, 0], beta=0.99)
    raw = np.array([0.01 / (1 - 0.99 ** 10), 0.01 / (1 - 0.99 ** 100)])
    assert raw == pytest.approx([0.1045829, 0.0157737], rel=1e-5)
    np.testing.assert_allclose(w[[1, 2]], raw * 2 / raw.sum())
    assert w.sum() == pytest.approx(2.0) and w[0] == 0 and w[3:].sum() == 0


def test_class_weights_favour_rare_classes_as_beta_grows():
    counts = [1000, 50, 7000, 0, 10, 30, 500]
    previous_ratio = 1.0
    for beta in (0.9, 0.99, 0.999, 0.9999):
        w = effective_number_weights(counts, beta)
        assert w.sum() == pytest.approx(6.0) and w[3] == 0  # six present classes
        ratio = w[4] / w[2]  # 10 buses vs 7000 cars
        assert ratio >= previous_ratio
        previous_ratio = ratio
    assert previous_ratio > 100  # near β → 1 weights approach 1/n_c: 7000/10 = 700


def test_no_classes_at_all_does_not_break():
    assert effective_number_weights([0] * 7, 0.99).sum() == 0
    with pytest.raises(ValueError, match="beta"):
        effective_number_weights([1] * 7, 1.0)
