# @package _global_
# No hand-made feature in the reward: the CNN reward looking from the block just placed (cnn_egocentric), taught by
# θ*'s labels, on +experiment=general's held-out layouts; a success is one learned weight, the same on every layout
# (outcome: added), every round's reward is fitted from scratch on every label so far, the rare endings are queried
# first, and the final training starts from a new agent (docs/algorithm.md, the feature-free loop):
#   python launch/rlhf.py -m +experiment=general_cnn seed=0,1,2 hydra/launcher=workstation threads=1
defaults:
  - general
  - override /reward_model: cnn_egocentric
  - override /query: outcomes

entry_point: rlhf
reward_model:
  model:
    outcome: added
  trainer:
    outcome_lr: 1.0e-2
    init: fresh               # every round's fit from the members' initial parameters (the report's: continue)
    buffer: 400               # ≥ schedule.total_queries: every label counts
    epochs: 250
rlhf:
  final_policy: fresh         # the final training from a new agent on the final reward (the report's: continue)
  judge_tasks: 14             # each round's exact judge: every held-out task (14) and a fixed 14 of the 42 training
                              # ones (every task of the family, each step's planes through the CNN, would outlast a round)
final_train:
  eval_episodes: 20           # the probe: 20 training layouts a gap, not 1
agent:
  sac:
    target_lower_bound: lowest_reward  # the critic's target bounded on this reward's scale, not θ*'s −2
name: general_cnn-mu${sim.friction}-seed${seed}
