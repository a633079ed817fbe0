"""What a ChronoGEM run leaves: the final states, the ancestry that rebuilds every state's trajectory, the
step statistics; replaying a final state, gathering the processes' pieces, and the goal file."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import torch

from chronogem import bridge
from chronogem.dataset import save_goals
from chronogem.distributed import Dist, gather_tree
from chronogem.envs import Env, State, rollout, take
from chronogem.explorer.config import ExplorerConfig


@dataclasses.dataclass
class StepStats:
    """What one ChronoGEM step reports."""

    step: int
    mean_log_prob: float  # over valid candidates; -mean_log_prob is the entropy estimate
    ess: float  # effective sample size of the normalised weights, (sum w)^2 / sum w^2
    max_weight: float  # largest normalised weight
    invalid: int  # candidates with diverged physics (NaN/inf or out of bounds)
    rejected: int  # candidates the prior rejected
    sim_s: float
    fit_s: float
    score_s: float
    resample_s: float
    exponent: float = 1.0  # beta of the weights density^-beta (below temperature under adaptive tempering)
    log_prob_std: float = 0.0  # spread (standard deviation) of the valid candidates' log-densities
    distinct: int = 0  # distinct survivors on this process (resampling copies; a blocked maze move repeats a point)


@dataclasses.dataclass
class Ancestry:
    """Enough to rebuild the full trajectory of every final state.

    ``parents[t][j]`` is the index, among the states kept after step t-1 (the initial states for t = 0),
    of the state that final-step-t survivor j was branched from; ``actions[t][j]`` the action taken."""

    initial: State  # the N initial states
    parents: list[jax.Array]  # T arrays (N,) int32
    actions: list[jax.Array]  # T arrays (N, action_dim)

    def lineage(self, i: int) -> np.ndarray:
        """(T + 1,) indices of final state ``i``'s ancestors: entry 0 indexes ``initial``, entry t the
        survivors of step t (so entry T is ``i``)."""
        parents = [np.asarray(p) for p in self.parents]
        path = [i]
        for p in reversed(parents):
            path.append(int(p[path[-1]]))
        return np.asarray(path[::-1])

    def trajectory_actions(self, i: int) -> np.ndarray:
        """(T, action_dim) actions that lead from the initial state ``lineage(i)[0]`` to final state i."""
        path = self.lineage(i)
        return np.stack([np.asarray(a)[path[t + 1]] for t, a in enumerate(self.actions)])

    def trajectory(self, i: int) -> tuple[State, np.ndarray]:
        """What replays final state ``i``: its lineage's initial state (a batch of one, full physics, the
        solver's warm start included) and the (T, action_dim) actions from there."""
        return take(self.initial, jnp.asarray([self.lineage(i)[0]])), self.trajectory_actions(i)


@dataclasses.dataclass
class ExploreResult:
    states: State  # the N final states
    ancestry: Ancestry
    stats: list[StepStats]
    interactions: int  # environment steps actually taken: K * N * T


def gather_result(result: ExploreResult, dist: Dist) -> ExploreResult:
    """The global ExploreResult from each process's piece: the N final and initial states, the (N,)
    global parents and the actions of every step in rank order, and the summed interaction count. The
    step statistics are this process's (their weights/ESS fields are already global)."""
    anc = result.ancestry
    parents = gather_tree(jnp.stack(anc.parents, 1), dist)  # (N, T)
    actions = gather_tree(jnp.stack(anc.actions, 1), dist)  # (N, T, action_dim)
    device = bridge.to_torch(parents).device
    interactions = int(dist.sum(torch.tensor([result.interactions], dtype=torch.int64, device=device))[0])
    return ExploreResult(
        states=gather_tree(result.states, dist),
        ancestry=Ancestry(initial=gather_tree(anc.initial, dist),
                          parents=[parents[:, t] for t in range(parents.shape[1])],
                          actions=[actions[:, t] for t in range(actions.shape[1])]),
        stats=result.stats, interactions=interactions)


def replay(env: Env, result: ExploreResult, i: int) -> State:
    """Re-simulate final state ``i`` from its initial state with its recorded actions (one state)."""
    start, actions = result.ancestry.trajectory(i)
    return _rollout(env, start, jnp.asarray(actions)[:, None])[0]  # actions (T, 1, action_dim)


# One compiled rollout per env (envs hash by identity), shared by every replay instead of a jit per call.
_rollout = jax.jit(rollout, static_argnums=0)


def save_result(path: str, env_name: str, result: ExploreResult, config: ExplorerConfig,
                env_overrides: dict | None = None, with_ancestry: bool = True, extra: dict | None = None) -> None:
    """Write a run's final states (and its ancestry) as a goal dataset (chronogem.dataset)."""
    anc = result.ancestry
    ancestry = None
    if with_ancestry:
        ancestry = {
            "initial": {k: np.asarray(v) for k, v in anc.initial.physics.items()},
            "initial_obs": np.asarray(anc.initial.obs),
            "parents": np.stack([np.asarray(p) for p in anc.parents]),
            "actions": np.stack([np.asarray(a) for a in anc.actions]),
        }
    save_goals(
        path, env=env_name, obs=np.asarray(result.states.obs),
        physics={k: np.asarray(v) for k, v in result.states.physics.items()},
        method="chronogem", config=dataclasses.asdict(config), seed=config.seed,
        interactions=result.interactions, env_overrides=env_overrides, ancestry=ancestry,
        extra={"stats": [dataclasses.asdict(s) for s in result.stats], **(extra or {})},
    )
