# @package _global_
# +experiment=general_cnn taught by the person-like teacher (feedback=person: it judges how the two constructions
# look, never the six features), with the report's warm-started fits and final training:
#   python launch/rlhf.py -m +experiment=person_cnn seed=0,1,2 hydra/launcher=workstation threads=1
defaults:
  - general_cnn
  - override /feedback: person

reward_model:
  trainer:
    init: continue
rlhf:
  final_policy: continue
name: person_cnn-mu${sim.friction}-seed${seed}
