# @package _global_
# The reward study (reward_study.yaml: the six query strategies × seeds 0–9 on +experiment=general's family) with the
# CPU-friendly CNN reward (reward_model=cnn, cnn_small) in place of the linear one, judged on the held-out part:
#   python launch/reward_only.py -m +experiment=reward_study_cnn hydra/launcher=workstation threads=1
# Fitted every 25 labels for 50 epochs from the last fit (init continue), not every 10 labels for 1 000 epochs as
# the linear reward is (in closed form there): at those a CNN run would take hours.
defaults:
  - reward_study
  - override /reward_model: cnn
  - _self_

entry_point: reward_only
reward_model:
  trainer:
    epochs: 50
reward_only:
  labels_per_fit: 25
  judge_parts: [heldout]
