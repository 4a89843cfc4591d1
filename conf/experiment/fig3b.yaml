# @package _global_
# Figure 3b: the loss (weighted MSE, WKLD); 5 seeds each.
# Fixed (docs/method.md): cfactor 0.3, beta 0.99, random downsampling, base decoder.
task_name: fig3b
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      loss: mse,wkld
      seed: 0,1,2,3,4
