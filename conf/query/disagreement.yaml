# The pairs on which the ensemble's predicted preference probability varies most.
_target_: bridge.rlhf.queries.DisagreementQuery
oversampling: 2           # candidate pairs per query
ensemble_size: 3          # ≥ 2; sets the number of reward models (overrides reward_model.ensemble_size).
                          # The report: 3; its outlook suggests 10
