# python launch/simulate.py [episodes=...] [gaps=[1,2]] [sim.friction=0.5] ...
defaults:
  - sim: default
  - _self_

episodes: 1000         # random episodes per gap
seed: 0
pictures: true         # a PNG and a GIF of the shortest successful construction per gap

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
  job:
    chdir: false
