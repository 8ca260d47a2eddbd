# Information-directed reward learning (IDRL, Lindner et al. 2021): the pairs whose labels tell most about which
# of the constructions some reward model ranks best is best (bridge.rlhf.idrl.IDRLQuery); ten reward models
# unless reward_model.ensemble_size says otherwise.
defaults:
  - idrl_schema
  - _self_

_target_: bridge.rlhf.idrl.IDRLQuery
oversampling: 2           # candidate pairs per query
