# @package _global_
# Table 2, row "RLHF linear", at the report's annex A.2 exactly, for a GPU or a long CPU run (README: how long):
#   python launch/rlhf.py +experiment=report [seed=0]        # rows: report (linear), report_disagreement,
#   python launch/rlhf.py -m +experiment=report_table2       # report_cnn; forward RL: report_forward_rl
# Every setting the annex gives is spelled out here, so that a change of a default elsewhere does not change
# this preset; bridge/study/report_settings.py holds the same values, against which the report marks a run † and
# lists what differs. The other report_* presets start from this one.
#   Table 4, the task: conf/sim/default.yaml (grid 15, μ 0.7, 15 blocks, gaps 1–7 at the right).
#   Table 5, SAC: agent=paper (1 + 4 convolutions of 64, 3 × 64 fully connected, batch norm, dueling; batch 512,
#     NAdam 1e-4 with weight decay 1e-4, τ 5e-4, one update per action, a buffer of 10⁶).
#   Table 6, reward learning: linear_report (NAdam, lr 1e-4); the last 100 comparisons; 1000 epochs per round;
#     400 queries over 21 rounds (round 0 + 20) on the hyperbolic schedule; 1000 policy episodes per round;
#     then 20 000 episodes on the final reward, with no early stop.
# Per-pair steps (reward_batch_size: 1): the annex's table says batch 32, but the report's code stepped its
# optimiser once per comparison (2.1 M steps a run for one model), and lr 1e-4 is a step size for that many
# steps: in batches of 32 a round's fit moved w by 0.5, one step per pair by 4.4 (‖w‖ = 5.4; measured on 100
# random-play comparisons). So "exactly" here is what the runs did: one step per pair, 0.5 ms a step on one
# core. rlhf.reward_batch_size=32 gives the table's reading.
# Kept from this project, as in every preset: the fixes of the original's defects (docs/algorithm.md,
# Differences), among them relabelling the replay buffer (rlhf.relabel=false restores the original's emptying).
defaults:
  - override /agent: paper
  - override /reward_model: linear_report
  - override /query: random
  - override /feedback: synthetic
  - override /schedule: hyperbolic
  - override /hydra/callbacks: mlflow_sweep

entry_point: rlhf
report_row: "RLHF linear"
schedule:
  total_queries: 400
  rounds: 21
  initial_fraction: 0.1
rlhf:
  policy_episodes: 1000
  reward_epochs: 1000
  reward_batch_size: 1        # one optimiser step per pair (above)
  reward_buffer: 100
  final_episodes: 20000
  final_stop_at_success: null # the report always trained the 20 000 episodes
  final_patience: null
name: report-${hydra:runtime.choices.reward_model}-${hydra:runtime.choices.query}-seed${seed}
