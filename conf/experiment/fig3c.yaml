# @package _global_
# Figure 3c: the crop factor (0.3, and 0.5 for the larger value the text lost); 5 seeds each.
# Fixed (docs/method.md): beta 0.99, WKLD, random downsampling, base decoder.
task_name: fig3c
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      cfactor: 0.3,0.5
      seed: 0,1,2,3,4
