# The bridge task as the report ran it (docs/task-and-physics.md; the report's annex A.2, Table 4).
# Checked against bridge.sim.TaskSettings: an unknown key or a value of the wrong type fails at composition.
defaults:
  - task_settings_schema
  - _self_

grid_size: 15
friction: 0.7          # μ of every block; 0.7 ≈ blocks set in mortar
max_blocks: 15         # the action that would place the 15th hexagon fails
gaps: [1, 2, 3, 4, 5, 6, 7]  # each episode draws its gap uniformly from these; also the gaps evaluated
gap_position: right    # right (the report's layout) | random
backend: clarabel      # stability solver path: clarabel (fast, direct) | cvxpy (reference)
solver: CLARABEL       # the cvxpy solver when backend=cvxpy: CLARABEL | HIGHS | SCS | ...
cache: true            # reuse verdicts of identical configurations (exact; a large speed-up)
