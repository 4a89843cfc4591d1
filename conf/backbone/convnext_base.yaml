# torchvision's ConvNeXt-Base (widths 128,256,512,1024, depths 3,3,27,3); every other key as
# convnext_small.yaml
defaults:
  - convnext_small
  - _self_
name: convnext_base
