"""Torch learners trained on batched JAX environments: the generic Soft Actor-Critic and its collector."""

from chronogem.agents.sac import (
    SAC,
    Actor,
    Collector,
    Critic,
    EnvTask,
    ReplayBuffer,
    RunningNorm,
    SACConfig,
    Task,
    polyak_update,
    evaluate,
    train,
    uniform_policy,
)

__all__ = [
    "Actor", "Collector", "Critic", "EnvTask", "ReplayBuffer", "RunningNorm", "SAC", "SACConfig", "Task", "evaluate",
    "polyak_update", "train", "uniform_policy",
]
