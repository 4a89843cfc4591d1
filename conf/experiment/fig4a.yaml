# @package _global_
# Figure 4a: the decoder (base = Eq. (3), dummy = one output neuron); 5 seeds each.
# Fixed (docs/method.md): cfactor 0.3, beta 0.99, WKLD, random downsampling.
task_name: fig4a
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      decoder: base,dummy
      seed: 0,1,2,3,4
