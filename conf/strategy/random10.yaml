# @package _global_
# A query strategy with the size of its ensemble, as one choice a sweep can vary: +strategy=random10 (uniform pairs
# with the ten reward models of disagreement10 and idrl: what the ensemble's size does without a choice of pairs)
defaults:
  - override /query: random
  - _self_

reward_model:
  ensemble_size: 10
