"""Exploration baselines the paper compares ChronoGEM with, each writing the same goal-set format."""

from chronogem.baselines.random_walk import RandomWalkConfig, num_walkers, random_walk_goals, save_random_walk
from chronogem.baselines.intrinsic import training_steps
from chronogem.baselines.rnd import RND, RNDConfig, rnd_goals, save_rnd
from chronogem.baselines.smm import SMM, SkillTask, SMMConfig, save_smm, smm_goals

__all__ = [
    "RND", "RNDConfig", "RandomWalkConfig", "SMM", "SMMConfig", "SkillTask", "num_walkers", "random_walk_goals",
    "rnd_goals", "save_random_walk", "save_rnd", "save_smm", "smm_goals", "training_steps",
]
