# @package _global_
# Shrinks any launch/rlhf.py run to seconds, for tests and for trying a change:
#   python launch/rlhf.py [+experiment=...] +debug=rlhf      (last: it wins over the preset's values)
envs: 4
progress: false
sim:
  gaps: [1, 2]
schedule:
  total_queries: 12
  rounds: 3
rlhf:
  policy_episodes: 12
  eval_episodes: 2
  heldout_pairs: 10
reward_model:
  trainer:
    epochs: 10
    batch_size: 4
final_train:
  total_episodes: 12
  stop_at_success: null
final_eval:
  report:
    episodes_per_gap: 2
  sampled:
    episodes_per_gap: 2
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
