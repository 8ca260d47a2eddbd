# Queries per round: 10 % in round 0, the rest with weights 1/(1+t)².
defaults:
  - hyperbolic
  - _self_

kind: inverse_quadratic
