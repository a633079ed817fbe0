"""Batched, resettable, pure-JAX environments: the 2-D maze and the MJX bodies."""

from chronogem.envs.core import (Env, State, batch_placement, clip_actions, random_walk, replicate, rollout, take,
                                 uniform_actions)
from chronogem.envs.registry import NAMES, make, obs_dim

__all__ = ["Env", "NAMES", "State", "batch_placement", "clip_actions", "make", "obs_dim", "random_walk", "replicate",
           "rollout", "take", "uniform_actions"]
