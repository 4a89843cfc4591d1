# near-miss downsampling (the KN most similar minority crops), docs/method.md
defaults:
  - rnd
  - _self_
strategy: nm1
