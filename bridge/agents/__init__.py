"""The learner: discrete SAC on torchrl's ``DiscreteSACLoss`` (networks, agent, training loop, evaluation)."""
