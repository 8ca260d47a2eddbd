# python launch/solve.py [gaps=[1,7]] [layouts=report] [node_budget=...] [pictures=false] [sim.friction=0.5]
# The exact search over constructions (bridge/sim/search.py): fewest blocks, the optimum under θ*, and the
# layouts that no construction bridges, for every gap and layout of the task.
defaults:
  - sim: default
  - _self_

gaps: ${sim.gaps}      # the gaps to solve (default: the task's)
layouts: all           # all: every column the right support fits, gap+1 .. grid_size-1 | report: the last column
node_budget: 1000000   # simulator steps per layout before it is reported undecided
gamma: 1.0             # discount of the optimum's return (1: undiscounted)
pictures: true         # a PNG and a text picture of each gap's fewest-block construction on the report's layout

hydra:
  run:
    dir: outputs/solve/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  job:
    chdir: false
