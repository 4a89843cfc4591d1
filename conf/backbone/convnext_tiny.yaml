# torchvision's ConvNeXt-Tiny (widths 96,192,384,768, depths 3,3,9,3); every other key as
# convnext_small.yaml
defaults:
  - convnext_small
  - _self_
name: convnext_tiny
