# The sampled (stochastic) policy on the training task: how reliably it builds.
defaults:
  - sampled_schema
  - _self_

_target_: bridge.agents.eval_protocols.SampledProtocol
episodes_per_gap: 100
