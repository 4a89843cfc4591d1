# @package _global_
# The demo (`make train`): the synthetic demo data set (generated on first use) and the CDR head
# on frozen ImageNet features of EfficientNet-Lite0 (its weights install with the project),
# computed once through the fast path and reused by later runs; a few minutes on a 2-core CPU.
# Crops (58 px) are upscaled to 116 px for the backbone, whose stage-5 and stage-6 pooled
# outputs join the 1280-d head features (1584-d). Everything else is the paper's
# (protocol=authors: rnd, WKLD, base decoder, β 0.99). The from-scratch ConvNeXt demo:
# experiment=demo_convnext.
defaults:
  - override /data: synthetic_demo
  - override /backbone: efficientnet_lite0

task_name: demo
# two threads: the feature store's one pass through Lite0 uses both cores
threads: 2
fast_path: true
backbone:
  input_size: 116
  taps: [stage5, stage6, head]
protocol:
  # deterministic frozen features (authors' train-mode backbone would store one stochastic-
  # depth draw per sample and serve it every epoch)
  train_mode: eval
sampling:
  # the demo pool has about 2000 cars
  majority_size: 1500
datamodule:
  batch_size: 128
# chosen by validation MAE only: lr among 1e-3 / 5e-4 / 3e-4 (seed 0; lr 1e-3 diverged once and
# stopped early), then patience 20 and 80 epochs over 10 and 60 (mean of seeds 0-2: 3.20 m
# against 3.41 m; a 10-epoch patience stopped seed 2 at epoch 27)
model:
  lr: 3.0e-4
trainer:
  max_epochs: 80
callbacks:
  early_stopping:
    patience: 20
