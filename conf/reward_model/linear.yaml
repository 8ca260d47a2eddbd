# r̂ = w·φ over the six features (action, closer, success, failure, sides, opposing), w ~ N(0, I), zero mean and
# ‖w‖ = 5.40 after every step. The report's exact settings: reward_model=linear_report (docs/algorithm.md).
defaults:
  - linear_schema
  - _self_

ensemble_size: null       # reward models; null: what the query strategy needs (3 for disagreement, entropy, info_gain; 10 for idrl; else 1)
model:
  _target_: bridge.rlhf.reward_models.LinearRewardModel
  normalisation: report   # report: zero mean, ‖w‖ = 5.40 | ball: ‖w‖ ≤ 5.40 (the original code) | none
trainer:                  # how every reward model is fitted (bridge.rlhf.reward_training.RewardTraining)
  epochs: 1000            # passes over the buffer per round
  batch_size: 32          # pairs per step; the report stepped once per pair (batch_size 1, lr 1e-4)
  buffer: 100             # the fit uses the last N comparisons (FIFO)
  init: continue          # continue: each round's fit starts from the last round's reward | fresh: from the initial one
  optimizer: adam         # adam (the original code) | nadam (the report's Table 6)
  lr: 1.0e-2
  weight_decay: 0.0
  bootstrap: null         # each member fits its own resample: null = on for 2+ members | true | false
