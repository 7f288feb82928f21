"""Relational reinforcement learning: relational state, graph matching, instance-based Q."""
