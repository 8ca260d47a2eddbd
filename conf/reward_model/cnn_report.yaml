# The report's CNN reward (annex A.2): the policy-style encoder, 1 + 4 convolutions of 64 channels (3×3, stride 1,
# no padding, batch norm), three fully connected layers of 64, NAdam at lr 3e-5 with weight decay 1e-4, bounded
# 5.40·tanh; it reads what cnn_small reads. About 50× cnn_small's arithmetic per image.
defaults:
  - cnn_small
  - _self_

model:
  network:
    conv_layers: 5
    channels: 64
    fc_layers: 3
    fc_width: 64
    batch_norm: true
