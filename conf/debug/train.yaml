# @package _global_
# Shrinks any launch/train.py run to seconds, for tests and for trying a change:
#   python launch/train.py [+experiment=...] +debug=train    (last: it wins over the preset's values)
envs: 4
progress: false
sim:
  gaps: [1, 2]
train:
  frames_per_batch: 32
  eval_episodes: 2
agent:
  network:
    conv_layers: 1
    channels: 8
    fc_layers: 1
  sac:
    warmup: 64
    batch_size: 32
    buffer_capacity: 5000
