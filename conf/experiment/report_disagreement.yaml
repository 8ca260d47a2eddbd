# @package _global_
# Table 2, row "RLHF disagreement", at the report's annex A.2 exactly (see report.yaml): the linear reward,
# queries where an ensemble of 3 disagrees most.
#   python launch/rlhf.py +experiment=report_disagreement [seed=0]
# The members also fit their own bootstrap resamples (reward_model.bootstrap, on for ensembles): the report's
# members differed only by their initialisation and converge to one optimum, so that their disagreement is
# noise (docs/algorithm.md, Disagreement); reward_model.bootstrap=false gives the original's members.
defaults:
  - report
  - override /query: disagreement

report_row: "RLHF disagreement"
query:
  ensemble_size: 3
