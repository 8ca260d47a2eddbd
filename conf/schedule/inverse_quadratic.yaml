defaults:
  - hyperbolic

kind: inverse_quadratic
