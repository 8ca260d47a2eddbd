# @package _global_
# A query strategy with the size of its ensemble, as one choice a sweep can vary: +strategy=idrl
defaults:
  - override /query: idrl
  - _self_

reward_model:
  ensemble_size: 10
