# @package _global_
# The second step of +experiment=general: μ is drawn per episode from [0.5, 0.7] as well, a quarter of that
# range (two bands between training ones) held out, and the policy swept over μ = 0.4 … 0.7 at the end:
#   python launch/train.py +experiment=general_friction
defaults:
  - /eval@final_eval.layouts: layouts
  - /eval@final_eval.heldout: heldout
  - /eval@final_eval.friction: friction
  - override /agent: egocentric   # as +experiment=general: the view from the block it builds on

sim:
  gap_position: random
  friction_range: [0.5, 0.7]
  heldout_fraction: 0.25
  split_seed: 0
name: general_friction-${hydra:job.name}-seed${seed}
