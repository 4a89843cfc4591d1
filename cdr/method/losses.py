"""Losses and class weights (docs/method.md §14, §15).

d_max = 80 m, e = (d_hat - d) / d_max, w_c the weight of the sample's class."""

from __future__ import annotations

import numpy as np
import torch

D_MAX = 80.0
LOSSES = ("mse", "wkld")


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, alpha: torch.Tensor | None,
                 weights: torch.Tensor, d_max: float = D_MAX) -> torch.Tensor:
    """mean over the batch of w_c · e² (α is not used)."""
    e = (pred - target) / d_max
    return (weights * e.square()).mean()


def wkld(pred: torch.Tensor, target: torch.Tensor, alpha: torch.Tensor, weights: torch.Tensor,
         d_max: float = D_MAX) -> torch.Tensor:
    """Weighted KL-divergence loss (after He et al., CVPR 2019), α a log-variance:
    ℓ = exp(−α)·e²/2 + α/2 for |e| <= 1, else exp(−α)·(|e| − 1/2) + α/2; mean of w_c · ℓ."""
    e = (pred - target) / d_max
    abs_e = e.abs()
    inv_var = torch.exp(-alpha)
    ell = torch.where(abs_e <= 1, inv_var * e.square() / 2, inv_var * (abs_e - 0.5)) + alpha / 2
    return (weights * ell).mean()


LOSS_FUNCTIONS = {"mse": weighted_mse, "wkld": wkld}


def sigma_metres(alpha: torch.Tensor, d_max: float = D_MAX) -> torch.Tensor:
    """Predicted standard deviation in metres: d_max · exp(α / 2)."""
    return d_max * torch.exp(alpha / 2)


def effective_number_weights(counts, beta: float) -> np.ndarray:
    """Class weights by the effective number of samples (Cui et al., CVPR 2019):
    w_c = (1 − β) / (1 − β^n_c) over the classes present (n_c > 0), rescaled to sum to the
    number of present classes; absent classes get 0. β = 0 gives ones."""
    counts = np.asarray(counts, dtype=np.float64)
    if not 0 <= beta < 1:
        raise ValueError(f"beta: must be in [0, 1), got {beta}")
    if (counts < 0).any():
        raise ValueError("class counts must be >= 0")
    present = counts > 0
    weights = np.zeros_like(counts)
    if not present.any():
        return weights
    weights[present] = (1.0 - beta) / (1.0 - np.power(beta, counts[present]))
    return weights * (present.sum() / weights[present].sum())
