# @package _global_
# +experiment=person_cnn at μ 0.4 on gaps 1–5, the gaps that have a bridge there; gaps 3–5 need a tower:
#   python launch/rlhf.py -m +experiment=person_cnn_towers seed=0,1,2 hydra/launcher=workstation threads=1
defaults:
  - person_cnn

sim:
  friction: 0.4
  gaps: [1, 2, 3, 4, 5]
