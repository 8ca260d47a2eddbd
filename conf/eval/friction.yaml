# Greedy on every layout of each gap at each μ of the sweep.
defaults:
  - friction_schema
  - _self_

_target_: bridge.agents.eval_protocols.FrictionProtocol
frictions: [0.4, 0.5, 0.6, 0.7]
