# @package _global_
# Table 2, row "RLHF CNN", at the report's annex A.2 exactly (see report.yaml): the report's CNN reward
# (conf/reward_model/cnn_report.yaml: its policy-style encoder, NAdam 3e-5, weight decay 1e-4), random queries.
#   python launch/rlhf.py +experiment=report_cnn [seed=0]
defaults:
  - report
  - override /reward_model: cnn_report

report_row: "RLHF CNN"
