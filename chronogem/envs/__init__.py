"""Batched, resettable, jittable environments: the 2-D maze (JAX) and the MuJoCo bodies (MJX or MuJoCo C)."""

from chronogem.envs.core import (Env, State, batch_placement, clip_actions, random_walk, replicate, rollout,
                                 step_in_chunks, take, uniform_actions, walk, walker_actions)
from chronogem.envs.registry import (BODY_NAMES, ENGINE_FIELDS, NAMES, engine_overrides, identity_overrides, make,
                                     obs_dim)
from chronogem.envs.spec import SPECS, EnvSpec, GymReward, spec

__all__ = [
    "BODY_NAMES", "ENGINE_FIELDS", "Env", "EnvSpec", "GymReward", "NAMES", "SPECS", "State", "batch_placement",
    "clip_actions", "engine_overrides", "identity_overrides", "make", "obs_dim", "random_walk", "replicate",
    "rollout", "spec", "step_in_chunks", "take", "uniform_actions", "walk", "walker_actions"
]
