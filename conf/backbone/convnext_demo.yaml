# A small ConvNeXt trained from scratch with the rest of the network (fast on a CPU at 58x58);
# 192-d pooled features. Every other key as convnext_small.yaml.
defaults:
  - convnext_small
  - _self_
name: convnext_demo
# stage widths (a custom ConvNeXt)
widths: [24, 48, 96, 192]
# blocks per stage
depths: [1, 1, 2, 1]
# no stochastic depth
stochastic_depth_prob: 0.0
pretrained: false
freeze: false
