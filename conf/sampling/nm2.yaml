# near-miss downsampling (the KN least similar minority crops), docs/method.md
defaults:
  - rnd
  - _self_
strategy: nm2
