# The pairs whose ensemble-mean preference probability is most uncertain (highest entropy).
_target_: bridge.rlhf.queries.EntropyQuery
oversampling: 2
ensemble_size: 3          # ≥ 2; sets the number of reward models (overrides reward_model.ensemble_size)
