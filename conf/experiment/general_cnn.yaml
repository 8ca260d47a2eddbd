# @package _global_
# The CPU-friendly CNN reward looking from the block just placed (reward_model=cnn_egocentric), taught by θ*, on
# +experiment=general's held-out layouts, fitted so that a success is worth the same on every layout: no
# hand-made feature in the reward (the teacher's labels come from θ*), judged on layouts training never saw.
# +experiment=person_cnn is the same taught by the person-like teacher. Every round's reward is fitted from scratch
# and the final training starts from a new agent (rlhf.reward_init and rlhf.final_policy below). Seeds 0, 1, 2 at
# μ 0.7 (2026-12-24): heldout and layouts 1.00 on every gap 1-7 in each seed. With the report's warm-started fits
# and final training (reward_init=continue final_policy=continue; 2026-12-23) gap 6's one held-out layout failed in
# every seed: the reward the 21 successive fits ended with ranked failures there above the bridge (README, docs/towers/).
# Over seeds:
#   python launch/rlhf.py -m +experiment=general_cnn seed=0,1,2 hydra/launcher=workstation threads=1
defaults:
  - general
  - override /reward_model: cnn_egocentric
  - override /query: outcomes

entry_point: rlhf
name: general_cnn-mu${sim.friction}-seed${seed}

# What a success is worth is one learned weight, the same on every layout (reward_model.model.outcome=added),
# learning at the linear reward's rate, and every fit uses every label so far. On two μ 0.4 runs' labels, the
# reward fitted like the default loop (the last 100, 1000 epochs, success joined with the picture) ranked the
# policy's failure at or above the fewest-block bridge on 6 of 9 and 25 of 31 of the layouts those runs
# failed; refitted on their first 300 labels for 333 epochs, on 3 and 8; with the added outcome, on 0 and 8;
# and with its weights at 1e-2, on 0 and 3 (launch/audit_reward.py --refit; docs/towers/). The fits' cost:
# 250 epochs over up to 400 labels, no more than 1000 over 100 in any round.
reward_model:
  model:
    outcome: added
    outcome_lr: 1.0e-2
rlhf:
  reward_init: fresh          # every round's fit from the members' initial parameters (the report's: continue)
  final_policy: fresh         # the final training from a new agent on the final reward (the report's: continue)
  reward_buffer: 400          # ≥ schedule.total_queries: every label counts (the default loop: the last 100)
  reward_epochs: 250
  final_probe_episodes: 20    # the final training's probe: 20 training layouts a gap, not 1 (one let μ 0.7's stop
                              # come with gap 6 at 0.50 on its training layouts)

# The rare endings first (query=outcomes): a freshly initialised policy bridges gaps 3–5 at μ 0.4 about once in
# 1 800 sampled episodes, and with uniform pairs one seed's 400 labels held none of those bridges; with this
# strategy the same seed labelled twelve in its first four rounds (docs/towers/).
# The critic's target bounded at the lowest reward stored, not at θ*'s −2: this reward makes a falling span's last
# step cost about −7, and a bound of −2 ranked that span above the tower. Continued from the same checkpoint of
# a final training stuck at 0.05 on gap 3's training layouts through its first six probes, the bound on the reward's
# scale gave 1.00 at the next probe, 10 000 transitions on, where the run left at −2 stayed at 0.05
# (docs/algorithm.md#a-lower-bound-on-the-scale-of-the-reward).
agent:
  sac:
    target_lower_bound: lowest_reward
