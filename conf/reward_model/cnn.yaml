# A reward from the state after each transition: an encoder shaped like the policy's, bounded 5.40·tanh.
ensemble_size: 1
model:
  _target_: bridge.rlhf.reward_models.CNNRewardModel
  network: ${agent.network}
  grid_size: ${sim.grid_size}
  lr: 3.0e-5              # NAdam
  weight_decay: 1.0e-4
  bound: 5.404
