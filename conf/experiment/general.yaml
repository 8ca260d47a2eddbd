# @package _global_
# Builders, not memorised trajectories: train on three quarters of every gap's bridgeable layouts (the right
# support anywhere it fits, where the exact search finds a bridge) and judge the policy on the quarter it never
# saw, beside the report's protocol. For either entry point:
#   python launch/train.py +experiment=general        python launch/rlhf.py +experiment=general
# The agent looks from the block it builds on (agent=egocentric, conf/agent/egocentric.yaml): with the default
# agent's grid-coordinate view, gap 3's held-out layouts failed in two seeds of five (agent=fast for that).
defaults:
  - /eval@final_eval.layouts: layouts
  - /eval@final_eval.heldout: heldout
  - override /agent: egocentric

sim:
  gap_position: random
  heldout_fraction: 0.25
  split_seed: 0
name: general-${hydra:job.name}-seed${seed}
