# @package _global_
# A query strategy with the size of its ensemble, as one choice a sweep can vary: +strategy=info_gain
defaults:
  - override /query: info_gain
  - _self_

reward_model:
  ensemble_size: 3
