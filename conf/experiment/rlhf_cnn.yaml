# @package _global_
# Table 2, row "RLHF CNN": a convolutional reward of the state after each transition, random queries:
#   python launch/rlhf.py -m +experiment=rlhf_cnn seed=0,1,2
defaults:
  - rlhf_linear
  - override /reward_model: cnn

report_row: "RLHF CNN"
