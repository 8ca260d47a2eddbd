# Queries per round: 10 % in round 0, the rest with weights 1/(1+t) (the report: 40, 26, 25, ..., 13).
defaults:
  - schedule_schema
  - _self_

_target_: bridge.rlhf.schedule.query_schedule
kind: hyperbolic          # hyperbolic | constant | inverse_quadratic
total_queries: 400
rounds: 21                # round 0 + 20
initial_fraction: 0.1
