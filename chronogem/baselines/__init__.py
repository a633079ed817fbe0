"""Exploration baselines the paper compares ChronoGEM with, each writing the same goal-set format."""

from chronogem.baselines.random_walk import RandomWalkConfig, num_walkers, random_walk_goals, save_random_walk

__all__ = ["RandomWalkConfig", "num_walkers", "random_walk_goals", "save_random_walk"]
