# The pairs whose ensemble-mean preference probability is most uncertain (highest entropy); three reward models
# unless reward_model.ensemble_size says otherwise.
defaults:
  - entropy_schema
  - _self_

_target_: bridge.rlhf.queries.EntropyQuery
oversampling: 2           # candidate pairs per query
