# @package _global_
# Sim-to-real (`make sim2real`, docs/results.md "Sim-to-real"): a model trained on the synthetic demo
# data set only, for real frames with label boxes (KITTI's label_2). The CDR head (Eq. 3
# decoder) takes the box inputs alone — log w, log h, centre column, bottom row, edge flag and
# the class (head=geometry; docs/method.md §23) — and not the crop's features: the
# synthetic world's geometry matches KITTI's, the look of its crops does not yet, and every
# head that took the frozen ImageNet features was worse on the synthetic validation split too.
# Chosen on the synthetic validation split only (mean weighted MAE over seeds 0-2, m):
#   image features, rnd 1500 / all cars (sampling=none)          5.11 / 4.69
#   + box inputs (geometry / geometry and class)                  4.61 / 4.53
#   box inputs alone, lr 3e-4 80 epochs / lr 1e-3 300 epochs      4.06 / 3.97
#   the latter with beta=0 / loss=mse                             3.95 / 3.95 (mse 3.947)
# `train.py experiment=sim2real` trains one seed (about a minute once the data set exists);
# `make sim2real` trains seeds 0-2 and tests each on the real frames (REAL=<object root>).
defaults:
  - override /data: synthetic_demo
  - override /protocol: clean
  - override /sampling: none
  - override /loss: mse
  - override /backbone: efficientnet_lite0
  - override /head: geometry

task_name: sim2real
threads: 2
data:
  # the label boxes of the synthetic frames: a model meant for label boxes trains on them
  boxes: labels
model:
  lr: 1.0e-3
datamodule:
  batch_size: 128
trainer:
  max_epochs: 300
callbacks:
  early_stopping:
    patience: 20
