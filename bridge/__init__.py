"""bridge-rlhf: robots that learn to build self-supporting bridges from preferences.

Packages, with dependencies pointing one way (each imports only those above it):

- ``bridge.sim``: the task itself (lattice, hexagons, contact-force stability, features, observation,
  pictures); numpy only, never torch.
- ``bridge.envs``: the torchrl environment over the simulator, and transition rewards.
- ``bridge.agents``: discrete SAC (networks, agent, training loop, evaluation).
"""
