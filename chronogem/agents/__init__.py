"""Torch learners trained on batched JAX environments: the generic Soft Actor-Critic and its collector."""

from chronogem.agents.sac import (
    GRAPH_MODES,
    SAC,
    UPDATE_MODES,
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
    fast_update,
    learner_update,
    train,
    uniform_policy,
)

__all__ = [
    "GRAPH_MODES", "UPDATE_MODES", "Actor", "Collector", "Critic", "EnvTask", "ReplayBuffer", "RunningNorm", "SAC", "SACConfig", "Task", "evaluate",
    "fast_update", "learner_update", "polyak_update", "train", "uniform_policy",
]
