# Greedy past what training saw: every layout the search bridges of wider gaps on a larger grid (by default the
# training grid + 6 and the three gaps past the training's widest), at the training μ (a range's top). Only the
# egocentric agent's network does not depend on the grid: +eval@final_eval.beyond=beyond with agent=egocentric, or
#   python launch/evaluate.py run_dir=<run> eval=beyond [eval.grid_size=25 eval.gaps=[11,12]]
defaults:
  - beyond_schema
  - _self_

_target_: bridge.agents.eval_protocols.BeyondProtocol
grid_size: null
gaps: null
friction: null
