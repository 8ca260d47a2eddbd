# The default agent (fast) looking from the block it builds on: the convolution's output re-centred on the last placed block in
# a 27×27 window (bridge.agents.networks.EgocentricEncoder), so that every layout of a gap looks the same. For tasks
# that move the supports (sim.gap_position=random; +experiment=general uses it).
name: egocentric
network:                # one 3×3 convolution of 8 channels, one hidden layer of 32 units
  conv_layers: 1
  channels: 8
  fc_layers: 1
  fc_width: 32
  batch_norm: false
  dueling: true
  view_radius: 13        # the window's half-width: 13 sees the whole 14×14 output of the convolution from any block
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
