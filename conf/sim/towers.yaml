# Low friction, where every fewest-block bridge starts with a tower (docs/towers/towers_map.png):
# at μ = 0.4 gaps 3–5 need 7 blocks, up, up, then span; gaps 1–2 still bridge with an arch, 6–7 not at all.
#   python launch/train.py sim=towers        python launch/rlhf.py sim=towers feedback=person
defaults:
  - task_settings_schema
  - _self_

grid_size: 15
friction: 0.4
max_blocks: 15
gaps: [3, 4, 5]
gap_position: right
backend: clarabel
solver: CLARABEL
cache: true
