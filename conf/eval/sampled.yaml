# The sampled (stochastic) policy on the training task: how reliably it builds.
_target_: bridge.agents.eval_protocols.SampledProtocol
episodes_per_gap: 100
