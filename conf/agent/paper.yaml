# The report's agent exactly (annex A.2, Table 5): about 1.5 s per update at batch 512 on a 2-core CPU.
defaults:
  - agent_schema
  - _self_

name: paper
network:
  conv_layers: 5        # 1 + 4 convolutions, 3×3, stride 1, no padding: 16 → 14 → 12 → 10 → 8 → 6
  channels: 64
  fc_layers: 3
  fc_width: 64
  batch_norm: true
  dueling: true
sac:
  gamma: 0.9
  batch_size: 512
  lr: 1.0e-4            # NAdam
  weight_decay: 1.0e-4
  tau: 5.0e-4
  alpha_init: 1.0
  alpha_lr: 1.0e-3
  target_entropy: 0.5   # nats
  target_lower_bound: -2.0
  updates_per_step: 1.0 # one update per action
  warmup: 512
  buffer_capacity: 1000000
  loss_function: smooth_l1
