"""Reinforcement learning from preferences: reward models, query strategies, feedback sources, the loop."""
