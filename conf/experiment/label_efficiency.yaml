# @package _global_
# Label efficiency: the learned reward and the policy trained on it against the number of labels, for each query
# strategy, over seeds, on +experiment=general's held-out layouts; one MLflow parent run (docs/results/label-efficiency.md):
#   python launch/rlhf.py -m +experiment=label_efficiency [seed=0,1,2] [hydra/launcher=workstation threads=1]
#   python launch/report.py --parent outputs/rlhf-sweeps/<time> --out <dir>     # label_efficiency.png, its table
# Every strategy, random included, fits the same ensemble of 3 linear reward models on every label so far, so only
# the choice of pairs differs; a reduced budget (6 rounds of 300 SAC episodes, up to 3 000 final episodes).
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
schedule:
  rounds: 6                   # the same for every budget, so that only the number of labels differs
rlhf:
  policy_episodes: 300
final_train:
  total_episodes: 3000
  eval_every: 2500
final_eval:
  report:
    episodes_per_gap: 20
  sampled:
    episodes_per_gap: 20
hydra:
  sweeper:
    params:
      schedule.total_queries: 25,50,100,200,400
      query: random,disagreement,entropy,info_gain
      seed: 0,1,2             # the command line's seed=... wins
name: label_efficiency-${hydra:runtime.choices.query}-q${schedule.total_queries}-seed${seed}
