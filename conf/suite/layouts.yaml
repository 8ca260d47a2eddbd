# @package _global_
# Tier "layouts" of the benchmark suite (docs/suite.md): +experiment=general's family. Grid 15, μ 0.7, gaps 1–7,
# the right support anywhere the exact search finds a bridge (56 layouts); a quarter of each gap's layouts held out
# (14: 3 3 2 2 2 1 1), the same split in every run. The family is too small for 30 held-out tasks a gap group: its
# two groups rest on 8 and 6.
#   python launch/rlhf.py +experiment=general_cnn +suite=layouts      python launch/certify.py +suite=layouts
defaults:
  - /suite_schema@suite
  - /eval@final_eval.heldout: heldout
  - /eval@final_eval.layouts: layouts
  - _self_

suite:
  name: layouts
  gap_groups: [[1, 2, 3], [4, 5, 6, 7]]
sim:
  grid_size: 15
  friction: 0.7
  friction_range: null
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5, 6, 7]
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
