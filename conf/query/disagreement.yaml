# The pairs on which the ensemble's predicted preference probability varies most.
_target_: bridge.rlhf.queries.DisagreementQuery
oversampling: 2           # candidate pairs per query
ensemble_size: 3          # the report: 3; its outlook suggests 10
