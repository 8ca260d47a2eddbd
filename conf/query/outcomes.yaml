# The pairs that show the round's rarest outcomes first: a candidate scores the share of its gap's episodes that
# ended as its rarer episode did (bridged, or how it failed); no reward model is asked, any ensemble size does.
_target_: bridge.rlhf.queries.OutcomeQuery
oversampling: 10          # candidate pairs per query: the round plays 20 episodes per query to find the rare ones
ensemble_size: null       # null: reward_model.ensemble_size, as for query=random
