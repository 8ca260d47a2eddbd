# @package _global_
# Table 2, row "RLHF CNN": a convolutional reward of the state after each transition, random queries:
#   python launch/rlhf.py -m +experiment=rlhf_cnn seed=0,1,2
defaults:
  - override /reward_model: cnn
  - override /query: random
  - override /feedback: synthetic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf
report_row: "RLHF CNN"  # its row in the report's Table 2 (launch/report.py flags runs of other presets)
