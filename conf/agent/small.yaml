# A little more capacity than the default (2 convolutions of 16 channels, 2 × 64 units).
defaults:
  - fast
  - _self_

name: small
network:
  conv_layers: 2
  channels: 16
  fc_layers: 2
  fc_width: 64
sac:
  updates_per_step: 0.25
