# Low friction, where every fewest-block bridge starts with a tower: at μ = 0.4 gaps 3–5 need 7 blocks, up, up,
# then span; gaps 1–2 still bridge with an arch, 6–7 not at all (docs/task-and-physics.md).
#   python launch/train.py sim=towers        python launch/rlhf.py sim=towers feedback=person
defaults:
  - default
  - _self_

friction: 0.4
gaps: [3, 4, 5]
