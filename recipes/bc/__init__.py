"""Behaviour cloning alone on the demos: the reward-free baseline of the RL recipes (recipes/bc)."""
