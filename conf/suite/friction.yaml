# @package _global_
# Tier "friction" of the benchmark suite (docs/suite.md): grid 15, every layout the search bridges at μ 0.35, μ drawn
# per episode from [0.35, 0.7]. Held out: a quarter of each gap's layouts (at every training band's centre) and
# two of the eight μ bands (every layout at their centres), the same split in every run: 152 held-out tasks, 80 in
# gaps 1–2 and 72 in gaps 3–5. Gaps 1–5: at μ 0.35 no layout of gaps 6–7 has a bridge, and gaps 3–5 need towers
# at the low end of the range.
#   python launch/rlhf.py +experiment=general_cnn +suite=friction      python launch/certify.py +suite=friction
defaults:
  - /suite_schema@suite
  - /eval@final_eval.heldout: heldout
  - /eval@final_eval.layouts: layouts
  - _self_

suite:
  name: friction
  gap_groups: [[1, 2], [3, 4, 5]]
sim:
  grid_size: 15
  friction: 0.7
  friction_range: [0.35, 0.7]
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5]
  gap_position: random
  heldout_fraction: 0.25
  split_seed: 0
final_eval:
  heldout:
    heldout_mu: centres
    gap_groups: ${suite.gap_groups}
  layouts:
    gap_groups: ${suite.gap_groups}
hydra:
  run:
    dir: outputs/${hydra:job.name}/${suite.name}/${name}   # a tier's run in its own folder: the same command on
                                                             # another tier never continues this one
