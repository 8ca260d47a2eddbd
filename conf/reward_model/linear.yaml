# r̂ = w·φ over the six features (action, closer, success, failure, sides, opposing), w ~ N(0, I).
ensemble_size: 1          # members (a query strategy that needs an ensemble sets its own size)
bootstrap: null           # each member fits its own resample of the comparisons: null = on for 2+ members,
                          # off for one model | true | false (members then differ by initialisation and order)
model:
  _target_: bridge.rlhf.reward_models.LinearRewardModel
  normalisation: report   # report: zero mean, ‖w‖ = 5.40 | ball: ‖w‖ ≤ 5.40 (the original code) | none
  optimizer: adam         # adam (the original code) | nadam (the report's Table 6)
  lr: 1.0e-2              # The report: 1e-4, but stepped once per pair (2 M steps a run); batched by
                          # 32 pairs there are 32× fewer steps, and 1e-2 converges within a round (measured).
                          # The report's settings exactly: +experiment=report
