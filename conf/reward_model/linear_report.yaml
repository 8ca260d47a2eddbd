# The report's linear reward (annex A.2, Table 6): NAdam at lr 1e-4, a step per pair.
defaults:
  - linear
  - _self_

trainer:
  optimizer: nadam
  lr: 1.0e-4
  batch_size: 1
