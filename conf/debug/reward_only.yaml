# @package _global_
# Shrinks any launch/reward_only.py run to seconds, for tests and for trying a change:
#   python launch/reward_only.py [+experiment=...] +debug=reward_only      (last: it wins over the preset's values)
envs: 4
progress: false
sim:
  gaps: [1, 2]
reward_only:
  budgets: [4, 8]
  labels_per_fit: 4
pool:
  random_episodes: 40
  policy_frames: [64]
  episodes_per_policy: 20
reward_model:
  trainer:
    epochs: 10
    batch_size: 4
agent:
  network:
    conv_layers: 1
    channels: 4
    fc_layers: 1
    fc_width: 16
  sac:
    warmup: 32
    batch_size: 16
    buffer_capacity: 5000
