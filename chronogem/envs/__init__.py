"""Batched, resettable, pure-JAX environments: the 2-D maze and the MJX bodies."""

from chronogem.envs.core import (Env, State, batch_placement, clip_actions, random_walk, replicate, rollout, take,
                                 uniform_actions)
from chronogem.envs.registry import BODY_NAMES, NAMES, TRAITS, Traits, make, obs_dim, traits

__all__ = ["BODY_NAMES", "Env", "NAMES", "State", "TRAITS", "Traits", "batch_placement", "clip_actions", "make",
           "obs_dim", "random_walk", "replicate", "rollout", "take", "traits", "uniform_actions"]
