# @package _global_
# Figure 3a: the downsampling strategy (random, NM1, NM2), with the MSE loss; 5 seeds each.
# Fixed (docs/method.md): cfactor 0.3, beta 0.99, base decoder.
defaults:
  - override /loss: mse
task_name: fig3a
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      sampling: rnd,nm1,nm2
      seed: 0,1,2,3,4
