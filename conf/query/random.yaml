# Pairs drawn uniformly without replacement from the round's episodes.
_target_: bridge.rlhf.queries.RandomQuery
ensemble_size: null       # null: reward_model.ensemble_size; a number here sets it, as the ensemble strategies' does
