defaults:
  - hyperbolic

kind: constant
