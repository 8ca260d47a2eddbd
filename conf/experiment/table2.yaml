# @package _global_
# The RLHF rows of the report's Table 2 over seeds, one MLflow parent run with a child run per job; the forward-RL
# row is launch/train.py's (+experiment=forward_rl). `make table2 SEEDS=0,1,2,3,4` runs both sweeps and the report:
#   python launch/rlhf.py -m +experiment=table2 [seed=0,1,2,3,4] [hydra/launcher=workstation|slurm]
defaults:
  - override /hydra/callbacks: mlflow_sweep

hydra:
  sweeper:
    params:
      experiment: rlhf_linear,rlhf_disagreement,rlhf_cnn
      seed: 0,1,2             # the command line's seed=... wins
