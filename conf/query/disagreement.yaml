# The pairs on which the ensemble's predicted preference probability varies most (three reward models unless
# reward_model.ensemble_size says otherwise; the report: 3, its outlook suggests 10).
defaults:
  - disagreement_schema
  - _self_

_target_: bridge.rlhf.queries.DisagreementQuery
oversampling: 2           # candidate pairs per query
