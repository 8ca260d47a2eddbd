# The default agent: one 3×3 convolution, one hidden layer; the cheapest found that still learns gaps 1–7.
defaults:
  - agent_schema
  - _self_

name: fast
network:                # one 3×3 convolution of 8 channels, one hidden layer of 32 units
  conv_layers: 1
  channels: 8
  fc_layers: 1
  fc_width: 32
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
  updates_per_step: 0.15  # SAC updates per environment transition (docs/results/updates-per-step.md)
  warmup: 1000
  buffer_capacity: 300000
  loss_function: smooth_l1
