"""The paper's rules above the model (docs/method.md): the two protocols' switches, the
losses, the metrics and the pinhole prior, augmentation, SSIM, class balancing and near-miss
selection. Plain functions and dataclasses; the training wing applies them."""
