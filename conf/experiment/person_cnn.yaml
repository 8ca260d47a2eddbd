# @package _global_
# Learning without hand-made features: +experiment=general_cnn (the CPU-friendly CNN reward looking from the block
# just placed, on +experiment=general's held-out layouts) taught by the person-like teacher (feedback=person: it
# judges what the two constructions look like, never the six features). At μ 0.7 on gaps 1–7;
# +experiment=person_cnn_towers is the same at μ 0.4, where gaps 3–5 need towers. Seeds 0, 1, 2 (2026-12-23): heldout
# 1.00 on every gap 1–7, 400 labels, 1.5–2 h each on one thread (docs/towers/). Over seeds:
#   python launch/rlhf.py -m +experiment=person_cnn seed=0,1,2 hydra/launcher=workstation threads=1
defaults:
  - general_cnn
  - override /feedback: person

name: person_cnn-mu${sim.friction}-seed${seed}

# Measured with the report's warm-started fits and final training (the figures above, and the towers at μ 0.4): their
# final rewards ranked 2, 0 and 4 sampled held-out failures at least as high as the bridge, θ*'s 21, 16 and 10
# (docs/towers/). +experiment=general_cnn's fits from scratch are not measured with this teacher.
rlhf:
  reward_init: continue
  final_policy: continue
