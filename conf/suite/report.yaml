# @package _global_
# Tier "report" of the benchmark suite (docs/suite.md): the report's task, kept as the saturated reference. One
# layout a gap (the right support in the last column), μ 0.7, gaps 1–7: nothing is held out, so its figure is the
# report protocol's (Table 2), and the held-out protocols a preset adds (+experiment=general, ...) are off here:
#   python launch/rlhf.py +suite=report        python launch/train.py +experiment=general +suite=report
defaults:
  - /suite_schema@suite
  - _self_

suite:
  name: report
  gap_groups: [[1, 2, 3], [4, 5], [6, 7]]
sim:
  grid_size: 15
  friction: 0.7
  friction_range: null
  max_blocks: 15
  gaps: [1, 2, 3, 4, 5, 6, 7]
  gap_position: right
  heldout_fraction: 0.0
final_eval:
  report:
    gap_groups: ${suite.gap_groups}
  heldout: null          # a preset's held-out protocols (+experiment=general, ...) have nothing to judge here
  layouts: null
hydra:
  run:
    dir: outputs/${hydra:job.name}/${suite.name}/${name}   # a tier's run in its own folder: the same command on
                                                             # another tier never continues this one
