"""bridge-rlhf: robots that learn to build self-supporting bridges from preferences.

Packages, with dependencies pointing one way (top depends on nothing of ours):

- ``bridge.sim``: the task itself (lattice, hexagons, contact-force stability, features, pictures);
  numpy only.
"""
