# Rare endings first: a candidate pair is rare where its rarer episode ended as at most rare_share of its gap's
# episodes did (bridged, or how it failed); rare pairs first, the rarest first, then uniform pairs as query=random.
# No reward model is asked: any reward_model.ensemble_size does (null: one).
defaults:
  - outcomes_schema
  - _self_

_target_: bridge.rlhf.queries.OutcomeQuery
oversampling: 10          # candidate pairs per query (only they feed the choice of pairs, never the replay buffer)
rare_share: 0.1           # an ending is rare where at most this share of its gap's episodes ended so
