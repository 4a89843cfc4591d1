# @package _global_
# The paper's figures on the KITTI-sized synthetic data set (`make reproduce-synthetic`, or
# `make fig3b DATA=synthetic`; docs/results.md): one delta for every
# figure, so the figures differ only in their own axis.
#   python train.py experiment=fig3b reproduce=synthetic
# data=synthetic (12 000 frames, about 37 000 prepared objects; generated on first use),
# under protocol=clean (the Makefile's PROTOCOL=authors overrides it for Figure 3b's second
# run), the paper's majority size 7000 (sampling/rnd.yaml), and the CDR head on frozen
# ImageNet EfficientNet-Lite0 features through the fast path: features computed once per
# crop factor and reused by every job. Training is the paper's (docs/method.md §16: batch
# 512, lr 5e-4, at most 300 epochs, patience 10): at this scale the demo's CPU settings are
# not needed, and nothing is tuned for any figure.
defaults:
  - override /data: synthetic
  - override /protocol: clean
  - override /backbone: efficientnet_lite0

threads: 2
# the fixed setting is one series of 3b, 3c, 4a and 4b, and rnd / MSE of 3a and 3b: those
# jobs train once (cdr/experiment/reuse.py)
reuse_finished: true
fast_path: true
backbone:
  input_size: 116
  taps: [stage5, stage6, head]
protocol:
  # deterministic frozen features, one store for every repeat (as the demo), under
  # PROTOCOL=authors too
  train_mode: eval
