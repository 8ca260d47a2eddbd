# @package _global_
# Table 2, row "RLHF disagreement": the linear reward, queries where an ensemble of 3 disagrees most:
#   python launch/rlhf.py -m +experiment=rlhf_disagreement seed=0,1,2
defaults:
  - rlhf_linear
  - override /query: disagreement

report_row: "RLHF disagreement"
