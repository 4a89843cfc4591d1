# python train.py [group=option ...] [key=value ...]    (python train.py --help lists the groups)
# Defaults are the paper's (docs/method.md §16, §18) under protocol=authors; the five
# ablation axes are one override each: sampling=, loss=, cfactor=, decoder=, beta=.
defaults:
  - _self_
  - paths: default
  - hydra: default
  - data: synthetic_demo
  - protocol: authors
  - crop: default
  - sampling: rnd
  - loss: wkld
  - decoder: base
  - backbone: convnext_small
  - model: default
  # what the head sees (model.box_inputs, model.image_features): appearance (the paper),
  # geometry, both
  - head: appearance
  - datamodule: default
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - experiment: null
  # the paper's figures on another data set at its scale: reproduce=synthetic
  - reproduce: null
  - hparams_search: null
  - debug: null
  - optional local: default

task_name: train
# run seed: model init, random downsampling/oversampling, the [authors] split, epoch order and
# augmentation draws; repeats use seed=0,1,2,3,4
seed: 0
# the crop factor λc (axis c): 0.3 or 0.5
cfactor: 0.3
# class-weight β (axis e): 0, 0.9, 0.99, 0.999
beta: 0.99
# fast path: frozen-backbone features computed once (needs backbone.freeze=true)
fast_path: false
# fast path: stored views per minority training sample (1: exact for clean without augmentation)
aug_views: 1
# fast path: seed of the stored views (fixed, so every repeat reuses one store)
features_seed: 0
# torch intra-op threads (null: torch's default)
threads: null
# continue a run killed mid-epoch: its run folder (loads its config, resumes from last.ckpt)
resume: null
# the validation metric returned to sweepers (computed on the best checkpoint; never a test metric)
optimized_metric: val/mae_weighted
# run the test set after training
test: true
# build the caches this job reads (generated data, object table, crops, the fast path's
# feature store) and stop, training nothing: warm them before a sweep or a cluster job
caches_only: false
# a job whose resolved config equals a finished job's (output folders aside, same code) takes
# that job's results instead of training again (cdr/experiment/reuse.py; sweeps that share a
# series, e.g. make reproduce-synthetic)
reuse_finished: false
