# The bridge task as the report ran it (task.md; report annex A.2, Table 4).
grid_size: 15
friction: 0.7          # μ of every block; 0.7 ≈ blocks set in mortar
max_blocks: 15         # the action that would place the 15th hexagon fails
gap_position: right    # right (the report's layout) | random
backend: clarabel      # stability solver path: clarabel (fast, direct) | cvxpy (reference)
solver: CLARABEL       # the cvxpy solver when backend=cvxpy: CLARABEL | HIGHS | SCS | ...
cache: true            # reuse verdicts of identical configurations (exact; a large speed-up)
