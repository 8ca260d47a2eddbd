# @package _global_
# +experiment=general with μ drawn per episode from [0.5, 0.7] as well, a quarter of that range (two bands between
# training ones) held out, and the policy swept over μ = 0.4 … 0.7 at the end:
#   python launch/train.py +experiment=general_friction
defaults:
  - general
  - /eval@final_eval.friction: friction

sim:
  friction_range: [0.5, 0.7]
name: general_friction-${hydra:job.name}-seed${seed}
