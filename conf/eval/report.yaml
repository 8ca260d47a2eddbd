# The report's Table 2: greedy on the training task, 100 episodes per gap (with the gap at the right and a
# fixed μ these are copies of one construction per gap: the figures say so).
defaults:
  - report_schema
  - _self_

_target_: bridge.agents.eval_protocols.ReportProtocol
episodes_per_gap: 100
