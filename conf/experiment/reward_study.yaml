# @package _global_
# The query strategies compared by the exact judge, with no policy: each strategy's reward learnt from the same
# recorded pool per seed, judged on +experiment=general's held-out tasks at 10 to 400 labels; one MLflow parent run
# (docs/results/label-efficiency.md):
#   python launch/reward_only.py -m +experiment=reward_study [hydra/launcher=workstation threads=1]
#   python launch/report.py --parent outputs/reward_only-sweeps/<time> --out <dir>   # the figure, its table, the tests
# random, entropy and info_gain fit three reward models, disagreement three or ten, idrl ten (conf/strategy/).
defaults:
  - override /agent: egocentric
  - _self_

entry_point: reward_only
sim:                          # +experiment=general's task family: three quarters of each gap's layouts to train on
  gap_position: random
  heldout_fraction: 0.25
  split_seed: 0
hydra:
  sweeper:
    params:
      +strategy: random,disagreement,disagreement10,entropy,info_gain,idrl
      seed: 0,1,2,3,4,5,6,7,8,9     # the command line's seed=... wins
name: reward_study-${hydra:runtime.choices.strategy}-${hydra:runtime.choices.reward_model}-seed${seed}
