"""bridge-rlhf: robots that learn to build self-supporting bridges from preferences.

Packages and modules, by layer, with dependencies pointing one way (each imports only those above it or beside it):

- ``bridge.sim``: the task itself (lattice, hexagons, contact-force stability, features, observation,
  the exact search, pictures); numpy only, never torch. ``bridge.devices``: where networks run.
  ``bridge.cluster``: the Slurm launcher and a job's pre-emption. ``bridge.rules``: the allowed range of every
  setting.
- ``bridge.envs``: the torchrl environment over the simulator, and transition rewards.
  ``bridge.agents``: discrete SAC (networks, agent, loss, replay, training loop, evaluation protocols).
  ``bridge.feedback``: the labelling web page and its durable query queue.
- ``bridge.rlhf``: the RLHF loop (reward models and their training, query strategies, teachers, schedule).
- ``bridge.tracking``: MLflow runs, logged models and tables, sweeps and their parent runs.
- ``bridge.study``: the report's tables from runs. ``bridge.checks``: settings checked before any work.
  ``bridge.configs``: the structured configs Hydra checks every group against while composing.
- ``bridge.experiment``: a composed config turned into the objects of a job (the entry points' shared part).
- ``bridge.benchmarks``: what the scripts in ``benchmarks/`` measure.

``tests/test_layering.py`` checks the direction and that there is no import circle.
"""
