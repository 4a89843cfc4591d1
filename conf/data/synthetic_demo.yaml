# The synthetic data set of the demo (`make train`): 1000 frames, about 3 100 prepared
# objects, generated in about 35 s on two cores, 2.5 GB. Every generator parameter
# is synthetic.yaml's; only the size differs.
#   python prepare.py data=synthetic_demo
defaults:
  - synthetic
  - _self_
name: synthetic_demo
synthetic:
  frames: 1000
  test_fraction: 0.15
