# @package _global_
# The RLHF rows of the report's Table 2 at its annex A.2 exactly, over seeds (report.yaml, report_disagreement,
# report_cnn), one MLflow parent run with a child run per job; days per job on a CPU (README):
#   python launch/rlhf.py -m +experiment=report_table2 [seed=0,1,2] [hydra/launcher=slurm]
#   python launch/train.py -m +experiment=report_forward_rl seed=0,1,2      # the forward-RL row
defaults:
  - override /hydra/callbacks: mlflow_sweep

hydra:
  sweeper:
    params:
      experiment: report,report_disagreement,report_cnn
      seed: 0,1,2             # the command line's seed=... wins
