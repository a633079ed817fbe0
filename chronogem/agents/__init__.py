"""Torch learners trained on batched JAX environments: the generic Soft Actor-Critic, its replay buffer,
the parallel JAX collector and the one training loop they share.

config.py     SACConfig, the update modes and precisions
networks.py   RunningNorm, FourierFeatures, Actor, Critic
replay.py     ReplayBuffer
losses.py     critic_target, critic_loss, actor_loss, alpha_loss: pure functions of tensors
learner.py    SAC: the update over a batch of tensors (the optimiser steps around the losses)
updates.py    a loop iteration's updates in each mode (eager, compiled, captured in CUDA graphs)
collector.py  Task, EnvTask, Collector (begin/finish of a vectorised env step), evaluate
loop.py       Loop.step, the iteration every learner calls; train() for a plain task
"""

from chronogem.agents.collector import Collector, EnvTask, PendingStep, Policy, Task, evaluate, uniform_policy
from chronogem.agents.config import AUTO, GRAPH_MODES, PRECISIONS, UPDATE_MODES, SACConfig, resolve_update_mode
from chronogem.agents.learner import SAC, polyak_update
from chronogem.agents.losses import actor_loss, alpha_loss, critic_loss, critic_target
from chronogem.agents.policy import POLICY_FORMAT, PolicyNet, policy_file, policy_header, policy_parts, read_policy
from chronogem.agents.loop import EpisodeSums, Every, Hooks, Loop, build_loop, read_back, run_loop, timed_read, train
from chronogem.agents.networks import Actor, Critic, FourierFeatures, RunningNorm, mlp
from chronogem.agents.replay import ReplayBuffer
from chronogem.agents.rollout import as_action, policy_rollout, step_with
from chronogem.agents.updates import EagerUpdates, GraphedUpdates, make_updates

__all__ = [
    "AUTO", "Actor", "Collector", "Critic", "EagerUpdates", "EnvTask", "EpisodeSums", "Every", "FourierFeatures",
    "GRAPH_MODES", "GraphedUpdates", "Hooks", "Loop", "POLICY_FORMAT", "PRECISIONS", "PendingStep", "Policy",
    "PolicyNet", "ReplayBuffer", "RunningNorm", "SAC", "SACConfig", "Task", "UPDATE_MODES", "actor_loss", "alpha_loss",
    "as_action", "build_loop", "critic_loss", "critic_target", "evaluate", "make_updates", "mlp", "policy_file",
    "policy_header", "policy_parts", "policy_rollout", "polyak_update", "read_back", "read_policy",
    "resolve_update_mode", "run_loop", "step_with", "timed_read", "train", "uniform_policy"
]
