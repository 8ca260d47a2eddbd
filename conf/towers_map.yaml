# python launch/towers_map.py [frictions=[0.7,0.4]] [block_caps=[14]] [gaps=[1,2,3]] [layouts=all] [out=docs/results/towers]
# Which gaps can be bridged at which friction, with how few blocks, and where every fewest-block
# construction has to start with a tower (the exact search; the report's layout, or every layout of each gap).
defaults:
  - sim: default
  - _self_

frictions: [0.7, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3]
block_caps: [14, 20]   # the most hexagons a construction may have (sim.max_blocks = cap + 1)
gaps: [1, 2, 3, 4, 5, 6, 7]
layouts: report        # report: the right support in the last column (towers_map.*); all: every column it fits in (towers_map_all.*)
out: null              # also copy the figure and the table here (e.g. docs/results/towers)

hydra:
  run:
    dir: outputs/towers_map/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  job:
    chdir: false
