"""bridge-rlhf: robots that learn to build self-supporting bridges from preferences.

Packages, with dependencies pointing one way (each imports only those above it):

- ``bridge.sim``: the task itself (lattice, hexagons, contact-force stability, features, observation,
  pictures); numpy only, never torch.
- ``bridge.envs``: the torchrl environment over the simulator, and transition rewards.
- ``bridge.agents``: discrete SAC (networks, agent, training loop, evaluation).
- ``bridge.feedback``: the labelling web page and its durable query queue.
- ``bridge.configs``: the structured configs Hydra checks while composing.
- ``bridge.rlhf``: the RLHF loop (reward models, query strategies, teachers, schedule).
- ``bridge.tracking``: MLflow runs, logged models and tables, sweeps and their parent runs.
- ``bridge.study`` and ``bridge.checks``: the report's tables from runs; settings checked before any work.
- ``bridge.experiment``: a composed config turned into the objects of a job (the entry points' shared part).

``tests/test_layering.py`` checks the direction and that there is no import circle.
"""
