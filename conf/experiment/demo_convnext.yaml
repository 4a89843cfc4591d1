# @package _global_
# The from-scratch demo: the synthetic demo data set (generated on first use), a small ConvNeXt
# trained end to end from scratch with the CDR head, a few minutes on a 2-core CPU; it does
# not beat the pinhole prior. Everything else is the paper's (protocol=authors, rnd,
# WKLD, base decoder, β 0.99). `make train` runs experiment=demo (pretrained EfficientNet-Lite0).
defaults:
  - override /data: synthetic_demo
  - override /backbone: convnext_demo

task_name: demo_convnext
# one thread: fastest for a small network on a small CPU
threads: 1
sampling:
  # the demo pool has about 2000 cars
  majority_size: 1500
datamodule:
  batch_size: 128
model:
  lr: 1.0e-3
trainer:
  max_epochs: 40
callbacks:
  early_stopping:
    patience: 8
