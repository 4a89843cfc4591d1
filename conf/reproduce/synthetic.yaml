# @package _global_
# The paper's figures on the KITTI-sized synthetic data set (`make reproduce-synthetic`, or
# `make fig3b DATA=synthetic`; README "Reproducing the paper's findings"): one delta for every
# figure, so the figures differ only in their own axis.
#   python train.py experiment=fig3b reproduce=synthetic
# data=synthetic (12 000 frames, about 37 000 prepared objects; generated on first use),
# under protocol=clean (the Makefile's PROTOCOL=authors overrides it for Figure 3b's second
# run), the paper's majority size 7000 (sampling/rnd.yaml), and the CDR head on frozen
# ImageNet EfficientNet-Lite0 features through the fast path: features computed once per
# crop factor and reused by every job. Backbone and head settings are the demo's
# (experiment=demo, chosen there on validation MAE), not tuned for any figure.
defaults:
  - override /data: synthetic
  - override /protocol: clean
  - override /backbone: efficientnet_lite0

threads: 2
fast_path: true
backbone:
  input_size: 116
  taps: [stage5, stage6, head]
  train_mode: eval
datamodule:
  batch_size: 128
model:
  lr: 3.0e-4
trainer:
  max_epochs: 80
callbacks:
  early_stopping:
    patience: 20
