# @package _global_
# Table 2, row "forward RL (θ*)": discrete SAC on θ* with the RLHF rows' budget (21 rounds × 1000 episodes +
# 20 000 final = 41 000 episodes), stopped once every gap's greedy probe reaches 0.95 (docs/algorithm.md):
#   python launch/train.py -m +experiment=forward_rl seed=0,1,2,3,4
defaults:
  - override /hydra/callbacks: mlflow_sweep

entry_point: train          # launch/rlhf.py refuses this preset
report_row: "forward RL (θ*)"
reward: linear
train:
  total_frames: null        # the episode budget decides
  total_episodes: 41000
  stop_at_success: 0.95
  eval_every: 10000
  eval_episodes: 100
name: forward_rl-${agent.name}-${reward}-seed${seed}
