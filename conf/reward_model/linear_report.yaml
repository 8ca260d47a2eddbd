# The report's linear reward (annex A.2, Table 6): r̂ = w·φ, w ~ N(0, I), zero mean and ‖w‖ = 5.40 after every
# step, NAdam at lr 1e-4. The report stepped once per pair: with it, rlhf.reward_batch_size=1 (+experiment=report).
defaults:
  - linear

model:
  optimizer: nadam
  lr: 1.0e-4
