# The default agent (fast) looking from the block it builds on: the convolution's output re-centred on the last
# placed block in a 27×27 window (bridge.agents.networks.EgocentricEncoder), so that every layout of a gap looks
# the same. For tasks that move the supports (sim.gap_position=random; +experiment=general uses it).
defaults:
  - fast
  - _self_

name: egocentric
network:
  view_radius: 13         # the window's half-width: 13 sees the whole 14×14 output of the convolution from any block
sac:
  updates_per_step: 0.25  # its held-out results were measured at 0.25 (fast's 0.15 is untried for this view)
