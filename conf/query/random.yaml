# Pairs drawn uniformly without replacement from the round's episodes.
_target_: bridge.rlhf.queries.RandomQuery
