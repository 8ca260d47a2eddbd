# A little more capacity than the default (2 convolutions of 16 channels, 2 × 64 units).
name: small
network:
  conv_layers: 2
  channels: 16
  fc_layers: 2
  fc_width: 64
  batch_norm: false
  dueling: true
sac:
  gamma: 0.9
  batch_size: 128
  lr: 3.0e-4
  weight_decay: 0.0
  tau: 5.0e-3
  alpha_init: 1.0
  alpha_lr: 1.0e-3
  target_entropy: 0.5
  target_lower_bound: -2.0
  updates_per_step: 0.25
  warmup: 1000
  buffer_capacity: 300000
  loss_function: smooth_l1
