# The paper's feature extractor (docs/method.md §12): torchvision's ConvNeXt-Small
# (widths 96,192,384,768, depths 3,3,27,3) with ImageNet weights, frozen; 768-d pooled features.
# a preset (convnext_tiny, convnext_small, convnext_base), or a free label when widths and depths are set
name: convnext_small
# stage widths: null for a preset (a custom ConvNeXt sets widths and depths, under another name)
widths: null
# blocks per stage: null for a preset
depths: null
# rate at the last block, rising linearly from 0 at the first; null: the preset's (0.4)
stochastic_depth_prob: null
# initial layer-scale value (loaded weights replace it)
layer_scale: 1.0e-6
# torchvision's IMAGENET1K_V1 weights, downloaded through torch.hub into <hub dir>/checkpoints
pretrained: true
# a local weights file (torchvision, official facebookresearch or timm format) instead; null: none
weights: null
# no gradient to the backbone
freeze: true
# (a frozen backbone's mode in training, train or eval: protocol.train_mode)
# crops resized to this side (antialiased bilinear) before the backbone; null: the crop side (the paper)
input_size: null
# which stages' pooled features are concatenated: null for a ConvNeXt (only its pooled output)
taps: null
