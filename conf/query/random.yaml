# Pairs drawn uniformly without replacement from the round's episodes (one reward model unless
# reward_model.ensemble_size says otherwise).
defaults:
  - random_schema
  - _self_

_target_: bridge.rlhf.queries.RandomQuery
