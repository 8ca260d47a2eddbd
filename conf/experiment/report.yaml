# @package _global_
# The report's annex A.2 exactly (Tables 4–6), frozen: every setting it gives is spelled out here, so that no
# change of a default elsewhere changes this study; bridge/study/report_settings.py holds the same values, against
# which launch/report.py marks a run † and lists what differs. Its Table 2 rows, for a GPU or a long CPU run:
#   python launch/rlhf.py +experiment=report [seed=0]                             # RLHF linear
#   python launch/rlhf.py +experiment=report query=disagreement [seed=0]          # RLHF disagreement
#   python launch/rlhf.py +experiment=report reward_model=cnn_report [seed=0]     # RLHF CNN
#   python launch/train.py +experiment=report_forward_rl [seed=0]                 # forward RL (θ*)
# One step per pair (trainer.batch_size 1): the annex's table says batch 32, but the report's code stepped its
# optimiser once per comparison, and lr 1e-4 is a step size for that many steps (docs/algorithm.md).
# Kept from this project, as in every preset: the fixes of the original's defects (docs/algorithm.md, Differences).
defaults:
  - override /agent: paper
  - override /reward_model: linear_report
  - override /query: random
  - override /feedback: synthetic
  - override /schedule: hyperbolic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf
sim:                          # Table 4
  grid_size: 15
  friction: 0.7
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5, 6, 7]
  gap_position: right
agent:                        # Table 5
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
reward_model:                 # Table 6 (the optimiser and its rate: reward_model=linear_report or cnn_report)
  trainer:
    epochs: 1000
    batch_size: 1
    buffer: 100
    init: continue
schedule:
  kind: hyperbolic
  total_queries: 400
  rounds: 21
  initial_fraction: 0.1
rlhf:
  policy_episodes: 1000
  final_policy: continue
  gamma: 0.9
final_train:
  total_episodes: 20000
  stop_at_success: null       # the report trained all 20 000 episodes
  patience: null
name: report-${hydra:runtime.choices.reward_model}-${hydra:runtime.choices.query}-seed${seed}
