# A CPU-friendly CNN reward of a step as a person sees it: the planes after the step (planes 6–7 mark the block
# just placed) and whether it ended the episode in success or failure; bounded 5.40·tanh. A round's fit (1000
# epochs over 100 comparisons, batches of 32) took 1.5–2 min on one core of the shared 2-core machine.
ensemble_size: 1
bootstrap: null           # as in linear.yaml: null = on for 2+ members, off for one model | true | false
model:
  _target_: bridge.rlhf.reward_models.CNNRewardModel
  network:                # one 3×3 convolution of 8 channels, one hidden layer of 32 units
    conv_layers: 1
    channels: 8
    fc_layers: 1
    fc_width: 32
    batch_norm: false
  step_features: [success, failure]  # features of the step read beside the planes ([]: the planes only)
  outcome: joined         # how they enter: joined (with the encoder's output, into the head) | added (a learned
                          # weight each, added to the picture's bounded reward: worth the same on every layout)
  outcome_lr: null        # the added weights' learning rate (null: lr's)
  grid_size: ${sim.grid_size}
  lr: 3.0e-5              # NAdam, the report's. Measured on 100 random-play comparisons, one round's fit: held-out
                          # accuracy 0.46 → 0.88 (0.86 at 1e-3, which overfits: loss 0.02 against 0.06)
  weight_decay: 1.0e-4
  bound: 5.404
