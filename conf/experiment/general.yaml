# @package _global_
# Builders, not memorised trajectories: train on three quarters of every gap's bridgeable layouts (the right
# support anywhere the exact search finds a bridge) and judge the policy on the quarter it never saw, beside the
# report's protocol, with the agent looking from the block it builds on (docs/algorithm.md, held-out protocols):
#   python launch/train.py +experiment=general        python launch/rlhf.py +experiment=general
defaults:
  - /eval@final_eval.layouts: layouts
  - /eval@final_eval.heldout: heldout
  - override /agent: egocentric

sim:
  gap_position: random
  heldout_fraction: 0.25
  split_seed: 0
name: general-${hydra:job.name}-seed${seed}
