# @package _global_
# Geometry against appearance (`make geometry-appearance DATA=synthetic`, docs/results.md):
# three heads on the same data, crops and frozen features — appearance (the paper's CDR
# head), geometry (the box inputs alone, no crop read) and both (docs/method.md §23) —
# over the learning curve's sizes, 3 seeds each. Training is the learning curve's (no
# downsampling, class weights β 0.99, WKLD, the clean protocol), the same for every head:
# nothing is tuned for any of them. The make target also runs the dummy decoder and the
# label boxes at all data (decoder=, data.boxes= on the command line) and tests the
# label-box models on real frames; with head=appearance the jobs are the learning curve's.
# The sizes fit data=synthetic; on a smaller data set give smaller ones on the command line.
defaults:
  - override /sampling: none
  - override /protocol: clean
task_name: geometry_appearance
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      head: appearance,geometry,both
      sampling.train_objects: 1500,3000,7000,14000,null
      seed: 0,1,2
