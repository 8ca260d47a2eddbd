# @package _global_
# Table 2, row "forward RL (θ*)": discrete SAC on the handcrafted reward θ*, for launch/train.py:
#   python launch/train.py -m +experiment=forward_rl seed=0,1,2,3,4 [hydra/launcher=workstation]
# Forward RL is its own entry point rather than a mode of the RLHF loop: it has no preferences, rounds or
# reward model to fit, and launch/train.py already logs the metrics the report reads (train/success_gap*,
# final/*). The budget is the RLHF rows' own, so that the rows compare like for like: 21 rounds × 1000
# episodes + 20 000 final episodes = 41 000 episodes, stopping early once every gap's greedy success reaches
# 0.95, then 100 greedy episodes per gap (Table 2).
defaults:
  - override /hydra/callbacks: mlflow_sweep

entry_point: train          # launch/rlhf.py refuses this preset (bridge.experiment.check_preset)
report_row: "forward RL (θ*)"  # its row in the report's Table 2 (launch/report.py flags runs of other presets)
reward: linear              # θ*
train:
  total_frames: 1000000     # a ceiling above 41 000 episodes × 15 actions: the episode budget decides
  total_episodes: 41000
  stop_at_success: 0.95
  eval_every: 10000
  eval_episodes: 100
name: forward_rl-${agent.name}-${reward}-seed${seed}
