# @package _global_
# Table 2, row "RLHF linear": a linear reward learned from 400 random queries answered by the synthetic θ*
# teacher, at this project's CPU settings (conf/rlhf.yaml; the report's annex A.2 exactly is +experiment=report):
#   python launch/rlhf.py -m +experiment=rlhf_linear seed=0,1,2
defaults:
  - override /reward_model: linear
  - override /query: random
  - override /feedback: synthetic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf           # launch/train.py refuses this preset (bridge.experiment.check_preset)
report_row: "RLHF linear"  # its row in the report's Table 2 (launch/report.py flags runs of other presets)
