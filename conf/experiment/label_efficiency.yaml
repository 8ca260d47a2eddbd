# @package _global_
# Label efficiency: how the learned reward and the policy trained on it improve with the number of labels,
# for each query strategy, over seeds; one MLflow parent run with a child run per job (docs/label-efficiency.md):
#   python launch/rlhf.py -m +experiment=label_efficiency [seed=0,1,2] [hydra/launcher=workstation threads=1]
#   python launch/report.py --parent outputs/rlhf-sweeps/<time> --out <dir>     # label_efficiency.png, its table
# 5 budgets × 4 strategies × 3 seeds = 60 jobs, trained like +experiment=general: random bridgeable layouts,
# a quarter of each gap's held out and judged by the heldout protocol at the end.
# A fair comparison: every strategy, random included, has the same ensemble of 3 linear reward models (each
# fitting its own bootstrap resample; query.ensemble_size below), and the policy is trained on the members'
# mean reward, so only the choice of pairs differs. The ensemble strategies draw 2 × as many candidate episodes (query.oversampling);
# those only feed the choice of pairs, never the policy's replay buffer. Every fit uses every label gathered so
# far (rlhf.reward_buffer = 400, the largest budget; the default loop fits on the last 100), so that a run of N
# labels learns from N labels.
# Reduced budget, so that the whole sweep fits a few hours of a 2-core machine: 6 rounds of 300 SAC episodes,
# then up to 3 000 episodes on the final reward (stopping once a greedy probe reaches 0.95 on every gap), and
# 20 episodes per gap for the report and sampled protocols. The full loop is conf/rlhf.yaml's default (21 rounds
# of 1000 episodes, then up to 20 000; 100 episodes per gap): add schedule.rounds=21 rlhf.policy_episodes=1000
# rlhf.final_episodes=20000 rlhf.final_eval_every=10000 final_eval.report.episodes_per_gap=100
# final_eval.sampled.episodes_per_gap=100 to the command for it.
# Measured on a 2-core CPU (threads=1, two jobs at a time, hydra/launcher=workstation; 2026-12-22): the 12 jobs of
# 25 labels in 44 min, the 24 of 100 and 400 labels in 64 min (2026-12-23, one at a time beside another run: the
# 24 of 50 and 200 labels in 68 min); a final training that never reaches 0.95 trains
# all 3 000 episodes (9 of those 36 did). The 60 jobs: about 3 h two at a time.
# The study below was run with the default agent in grid coordinates (agent=fast) at its then 0.25 SAC updates per
# transition, both kept here so that its figures hold; +experiment=general itself now uses agent=egocentric (add
# agent=egocentric to the command for it).
defaults:
  - general
  - override /agent: fast
  - override /reward_model: linear
  - override /feedback: synthetic
  - override /schedule: hyperbolic
  - override /hydra/callbacks: mlflow_sweep
  - _self_

entry_point: rlhf
agent:
  sac:
    updates_per_step: 0.25    # the study's (agent=fast's default until 2026-12-24, 0.15 since)
query:
  ensemble_size: 3            # every strategy's, random's too: query.ensemble_size=5 changes them all
schedule:
  rounds: 6                   # the same for every budget, so that only the number of labels differs (default 21)
rlhf:
  reward_buffer: 400          # ≥ the largest budget: every label counts
  policy_episodes: 300        # SAC episodes per round (default 1000)
  final_episodes: 3000        # on the final reward, stopped early by the probe (default 20 000)
  final_eval_every: 2500
final_eval:
  report:
    episodes_per_gap: 20
  sampled:
    episodes_per_gap: 20
hydra:
  sweeper:
    params:
      schedule.total_queries: 25,50,100,200,400
      query: random,disagreement,entropy,info_gain
      seed: 0,1,2             # the command line's seed=... wins
name: label_efficiency-${hydra:runtime.choices.query}-q${schedule.total_queries}-seed${seed}
