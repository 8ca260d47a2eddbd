# @package _global_
# Table 2, row "RLHF linear": a linear reward from 400 random queries answered by θ*, this project's CPU settings:
#   python launch/rlhf.py -m +experiment=rlhf_linear seed=0,1,2       (all rows: +experiment=table2)
defaults:
  - override /reward_model: linear
  - override /query: random
  - override /feedback: synthetic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf           # launch/train.py refuses this preset
report_row: "RLHF linear"
