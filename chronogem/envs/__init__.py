"""Batched, resettable, jittable environments: the 2-D maze (JAX) and the MuJoCo bodies (MJX or MuJoCo C)."""

from chronogem.envs.core import (Env, State, batch_placement, clip_actions, random_walk, replicate, rollout, take,
                                 uniform_actions)
from chronogem.envs.registry import (BODY_NAMES, ENGINE_FIELDS, NAMES, TRAITS, Traits, engine_overrides,
                                     identity_overrides, make, obs_dim, traits)

__all__ = ["BODY_NAMES", "ENGINE_FIELDS", "Env", "NAMES", "State", "TRAITS", "Traits", "batch_placement", "clip_actions", "engine_overrides",
           "identity_overrides", "make",
           "obs_dim", "random_walk", "replicate", "rollout", "take", "traits", "uniform_actions"]
