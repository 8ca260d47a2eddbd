# cnn_small looking from the block just placed: its convolution's output cut to a 27×27 window centred on that
# block (the view of agent=egocentric), so that a step is judged alike on every layout of a gap.
#   python launch/rlhf.py +experiment=general reward_model=cnn_egocentric
defaults:
  - cnn_small
  - _self_

model:
  network:
    view_radius: 13
