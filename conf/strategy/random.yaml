# @package _global_
# A query strategy with the size of its ensemble, as one choice a sweep can vary: +strategy=random
defaults:
  - override /query: random
  - _self_

reward_model:
  ensemble_size: 3
