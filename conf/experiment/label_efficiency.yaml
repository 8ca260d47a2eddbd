# @package _global_
# Label efficiency with the policy in the loop: the learned reward and the policy trained on it against the number
# of labels, per query strategy, over seeds, on +experiment=general's held-out layouts with its egocentric agent at
# the loop's full budget; one MLflow parent run. The reward alone, judged exactly with no policy, is
# +experiment=reward_study (launch/reward_only.py; docs/results/label-efficiency.md):
#   python launch/rlhf.py -m +experiment=label_efficiency [hydra/launcher=workstation threads=1]
#   python launch/report.py --parent outputs/rlhf-sweeps/<time> --out <dir>     # label_efficiency.png, its table
# Every strategy, random included, fits the same ensemble of 3 linear reward models on every label so far, so only
# the choice of pairs differs.
defaults:
  - general
  - override /reward_model: linear
  - override /feedback: synthetic
  - override /schedule: hyperbolic
  - override /hydra/callbacks: mlflow_sweep
  - _self_

entry_point: rlhf
reward_model:
  ensemble_size: 3
  trainer:
    buffer: 400               # ≥ the largest budget: every label counts
hydra:
  sweeper:
    params:
      schedule.total_queries: 25,100,400
      query: random,disagreement,entropy,info_gain
      seed: 0,1,2             # the command line's seed=... wins
name: label_efficiency-${hydra:runtime.choices.query}-q${schedule.total_queries}-seed${seed}
