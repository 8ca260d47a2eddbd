# @package _global_
# Table 2, row "forward RL (θ*)", at the report's annex A.2 exactly: agent=paper on θ* for the annex's
# 20 000 training episodes, with no early stop, for launch/train.py:
#   python launch/train.py +experiment=report_forward_rl [seed=0]
# (+experiment=forward_rl gives the RLHF rows' budget instead, 41 000 episodes, and the CPU-friendly agent.)
defaults:
  - override /agent: paper
  - override /hydra/callbacks: mlflow_sweep

entry_point: train
report_row: "forward RL (θ*)"
reward: linear
train:
  total_frames: 1000000       # a ceiling above 20 000 episodes × 15 actions: the episode budget decides
  total_episodes: 20000
  stop_at_success: null
name: report_forward_rl-seed${seed}
