# Queries per round: 10 % in round 0, the rest evenly.
defaults:
  - hyperbolic
  - _self_

kind: constant
