# The pairs whose label tells most about which ensemble member is right: the mutual information between the
# label and the member (BALD), H(mean P) − mean H(P) over the members' predicted P(σ¹ ≻ σ²).
_target_: bridge.rlhf.queries.InfoGainQuery
oversampling: 2           # candidate pairs per query
ensemble_size: 3          # ≥ 2; sets the number of reward models (overrides reward_model.ensemble_size)
