# Greedy on every training layout of each gap (what the policy was trained on), at each training μ band's centre.
defaults:
  - layouts_schema
  - _self_

_target_: bridge.agents.eval_protocols.LayoutsProtocol
