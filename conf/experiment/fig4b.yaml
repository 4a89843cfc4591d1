# @package _global_
# Figure 4b: the class-weight beta (the text confirms 0.9 and 0.99; 0 and 0.999 added); 5 seeds.
# Fixed (docs/method.md): cfactor 0.3, WKLD, random downsampling, base decoder.
task_name: fig4b
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      beta: 0,0.9,0.99,0.999
      seed: 0,1,2,3,4
