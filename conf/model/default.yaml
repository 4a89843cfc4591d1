# Adam over the trainable parameters (docs/method.md: lr 5e-4)
lr: 5.0e-4
# the regression block after the backbone features (docs/method.md: 512, 256, 128, 64, 32)
widths: [512, 256, 128, 64, 32]
# auto: store the backbone's weights in checkpoints only when it is trained (a frozen one is
# re-attached by its weights hash); true / false to force
save_backbone: auto
# feed the backbone channels_last tensors (faster on CPU and GPU)
channels_last: true
# share of the normalised backbone features dropped in training (not the box inputs of
# head=both); not in the paper (0)
feature_dropout: 0.0
