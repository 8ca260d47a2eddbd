# The pairs whose label tells most about which ensemble member is right: the mutual information between the
# label and the member (BALD), H(mean P) − mean H(P) over the members' predicted P(σ¹ ≻ σ²); three reward models
# unless reward_model.ensemble_size says otherwise.
defaults:
  - info_gain_schema
  - _self_

_target_: bridge.rlhf.queries.InfoGainQuery
oversampling: 2           # candidate pairs per query
