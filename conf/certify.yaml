# python launch/certify.py +suite=<tier> [ship=true]
# Certifies a tier of the benchmark suite (conf/suite/) with the exact search: the layouts of every gap that some
# construction bridges at the tier's lowest μ (no episode is drawn on the others), and the fewest blocks and the
# best return under θ* of every task its held-out and training protocols play. Answers are kept in this machine's
# cache; ship=true also writes them into the package's files (bridge/sim/*.json), so that users need not search.
defaults:
  - sim: default
  - eval@final_eval.report: report   # the report's tier certifies its one layout a gap; the others, their protocols'
  - _self_

name: ${now:%Y-%m-%d_%H-%M-%S}   # the run folder's: outputs/certify/<tier>/<name>
ship: false            # copy the answers into bridge/sim/solvable_layouts.json and task_solutions.json
workers: 1             # processes searching at once (null: one per core; each imports the search first)
progress: true

hydra:
  run:
    dir: outputs/certify/${name}
  job:
    chdir: false
