# A CPU-friendly CNN reward of a step as a person sees it: the planes after the step (planes 6–7 mark the block
# just placed) and whether it ended the episode in success or failure; bounded 5.40·tanh (docs/algorithm.md).
defaults:
  - cnn_schema
  - _self_

ensemble_size: null       # as in linear.yaml
model:
  _target_: bridge.rlhf.reward_models.CNNRewardModel
  network:                # one 3×3 convolution of 8 channels, one hidden layer of 32 units
    conv_layers: 1
    channels: 8
    fc_layers: 1
    fc_width: 32
    batch_norm: false
  step_features: [success, failure]  # features of the step read beside the planes ([]: the planes only)
  outcome: joined         # joined: with the encoder's output, into the head | added: a learned weight each, added
                          # to the picture's bounded reward (worth the same on every layout)
  grid_size: ${sim.grid_size}
  bound: 5.404
trainer:
  optimizer: nadam        # the report's CNN settings
  lr: 3.0e-5
  weight_decay: 1.0e-4
  outcome_lr: null        # the added weights' learning rate (null: lr's)
