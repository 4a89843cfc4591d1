# @package _global_
# The learning curve: weighted and unweighted MAE against the number of training
# objects, 3 seeds per size, the pinhole prior and the Monodepth2-like baseline as flat lines
# (learning_curve.png and learning_curve.md in the sweep folder). Each size trains on whole
# frames of the clean train split (sampling.train_objects; smaller sets lie inside larger ones,
# null: all of it) and is validated on the same valid split. No downsampling
# (sampling=none): with the majority size fixed at 7000 every size above it would train on
# the same cars; class weights (β 0.99) alone balance the classes, as in Figure 4b.
# The sizes fit data=synthetic (`make learning-curve DATA=synthetic`); on a smaller data set
# give smaller ones on the command line: sampling.train_objects=250,500,1000,null
defaults:
  - override /sampling: none
  - override /protocol: clean
task_name: learning_curve
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      sampling.train_objects: 1500,3000,7000,14000,null
      seed: 0,1,2
