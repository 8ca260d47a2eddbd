# Rare endings first: a candidate pair is rare where its rarer episode ended as at most rare_share of its gap's
# episodes did (bridged, or how it failed); rare pairs first, the rarest first, then uniform pairs as query=random.
# No reward model is asked, any ensemble size does.
_target_: bridge.rlhf.queries.OutcomeQuery
oversampling: 10          # candidate pairs per query: the round plays 20 episodes per query to find the rare ones
rare_share: 0.1           # an ending is rare where at most this share of its gap's episodes ended so; rare pairs first, then random
ensemble_size: null       # null: reward_model.ensemble_size, as for query=random
