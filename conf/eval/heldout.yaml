# Greedy on what training never saw: every held-out layout, and every layout at μ from each held-out band.
# Needs sim.heldout_fraction > 0 (with sim.gap_position=random and/or a sim.friction_range).
defaults:
  - heldout_schema
  - _self_

_target_: bridge.agents.eval_protocols.HeldoutProtocol
