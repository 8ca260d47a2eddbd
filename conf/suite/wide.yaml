# @package _global_
# Tier "wide" of the benchmark suite (docs/suite.md): a larger grid and wider gaps. Grid 21, μ 0.7, gaps 1–10 (the
# report's layout of gap 10 needs 9 blocks), every layout the search bridges (125 of 145); half of each gap's
# layouts held out (63: 30 in gaps 1–4, 33 in gaps 5–10), the same split in every run, so that each group's
# held-out success rests on 30 tasks or more; training draws from the other 62.
#   python launch/rlhf.py +experiment=general_cnn +suite=wide      python launch/certify.py +suite=wide
defaults:
  - /suite_schema@suite
  - /eval@final_eval.heldout: heldout
  - /eval@final_eval.layouts: layouts
  - _self_

suite:
  name: wide
  gap_groups: [[1, 2, 3, 4], [5, 6, 7, 8, 9, 10]]
sim:
  grid_size: 21
  friction: 0.7
  friction_range: null
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
  gap_position: random
  heldout_fraction: 0.5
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
