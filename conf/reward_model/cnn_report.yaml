# The report's CNN reward (annex A.2): the policy-style encoder, 1 + 4 convolutions of 64 channels (3×3,
# stride 1, no padding, batch norm: 16 → 14 → 12 → 10 → 8 → 6), three fully connected layers of 64, NAdam at
# lr 3e-5 with weight decay 1e-4, bounded 5.40·tanh. It reads what cnn_small reads (the planes after the step,
# and success and failure). About 50× the arithmetic of cnn_small per image (15 M multiply-adds): a long run.
ensemble_size: 1
bootstrap: null           # as in linear.yaml: null = on for 2+ members, off for one model | true | false
model:
  _target_: bridge.rlhf.reward_models.CNNRewardModel
  network:
    conv_layers: 5
    channels: 64
    fc_layers: 3
    fc_width: 64
    batch_norm: true
  step_features: [success, failure]
  outcome: joined
  outcome_lr: null
  grid_size: ${sim.grid_size}
  lr: 3.0e-5              # NAdam, the report's
  weight_decay: 1.0e-4
  bound: 5.404
