# @package _global_
# The whole loop in about two minutes: python launch/rlhf.py +experiment=quick
schedule:
  total_queries: 60
  rounds: 5
rlhf:
  policy_episodes: 200
  eval_episodes: 3
  heldout_pairs: 100
final_train:
  total_episodes: 3000
  eval_every: 2500
final_eval:
  report:
    episodes_per_gap: 10
  sampled:
    episodes_per_gap: 10
name: quick-${hydra:runtime.choices.reward_model}-${hydra:runtime.choices.query}-${hydra:runtime.choices.feedback}-seed${seed}
