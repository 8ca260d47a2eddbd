# @package _global_
# Table 2, row "RLHF disagreement": the linear reward, with each round's queries chosen where an ensemble of
# 3 reward models disagrees most (out of 2 × as many candidate pairs):
#   python launch/rlhf.py -m +experiment=rlhf_disagreement seed=0,1,2
defaults:
  - override /reward_model: linear
  - override /query: disagreement
  - override /feedback: synthetic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf
report_row: "RLHF disagreement"  # its row in the report's Table 2 (launch/report.py flags runs of other presets)
