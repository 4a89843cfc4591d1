# python eval.py ckpt=<checkpoint or run folder> data=<preset> [data.root=...] [split=test]
# Tests a trained model on any prepared data set (crops made with the checkpoint's settings).
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic_demo

task_name: eval
ckpt: ???
# which objects: test (source_split test), pool, or all
split: test
batch_size: 512
accelerator: auto
