# @package _global_
# Table 2, row "forward RL (θ*)", at the report's annex A.2 exactly, frozen (see report.yaml): agent=paper on θ*
# for 20 000 training episodes, with no early stop:
#   python launch/train.py +experiment=report_forward_rl [seed=0]
defaults:
  - override /agent: paper
  - override /hydra/callbacks: mlflow_sweep

entry_point: train
report_row: "forward RL (θ*)"
reward: linear
sim:
  grid_size: 15
  friction: 0.7
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5, 6, 7]
  gap_position: right
agent:
  name: paper
  network:
    conv_layers: 5
    channels: 64
    fc_layers: 3
    fc_width: 64
    batch_norm: true
    dueling: true
    view_radius: null
  sac:
    gamma: 0.9
    batch_size: 512
    lr: 1.0e-4
    weight_decay: 1.0e-4
    tau: 5.0e-4
    alpha_init: 1.0
    alpha_lr: 1.0e-3
    target_entropy: 0.5
    target_lower_bound: -2.0
    updates_per_step: 1.0
    warmup: 512
    buffer_capacity: 1000000
    loss_function: smooth_l1
train:
  total_frames: null
  total_episodes: 20000
  stop_at_success: null
name: report_forward_rl-seed${seed}
