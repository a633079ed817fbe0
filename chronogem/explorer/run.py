"""The ChronoGEM loop: branch K uniform actions from each of N states, fit the density on the N*K
candidates, weigh and resample N of them, T times (``Explorer``; the package docstring says how)."""

from __future__ import annotations

import functools
import time
import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import torch
from tqdm import tqdm

from chronogem import bridge, density
from chronogem.dataset import distinct_rows
from chronogem.distributed import Dist, gather_scores, my_draws, shard, take_global
from chronogem.envs import Env, State, replicate, step_in_chunks, take, uniform_actions
from chronogem.explorer.config import ExplorerConfig, Prior, compiles_density, few_updates_warning
from chronogem.explorer.result import Ancestry, ExploreResult, StepStats, gather_result
from chronogem.explorer.weights import WeightSummary, log_weights, resample, weight_exponent
from chronogem.precision import matmul_precision


def _valid(state: State, max_abs_obs: float) -> jax.Array:
    """(num,) true where every physics leaf is finite and the observation stays inside the bounds."""
    ok = jnp.all(jnp.isfinite(state.obs), axis=1) & jnp.all(jnp.abs(state.obs) <= max_abs_obs, axis=1)
    for leaf in jax.tree_util.tree_leaves(state.physics):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            ok &= jnp.all(jnp.isfinite(leaf.reshape(leaf.shape[0], -1)), axis=1)
    return ok


class Explorer:
    """Runs ChronoGEM on one env. Build once, call ``run()``; the density model and its optimiser live on
    the explorer, so a run warm-starts them step after step.

    With ``dist`` (chronogem.distributed.init under torchrun) this process simulates N/W of the states, the
    density model is trained data-parallel and the resampling is global and exact (see that module); every
    process builds the explorer with the same config and calls ``run()`` together."""

    def __init__(self, env: Env, config: ExplorerConfig, prior: Prior | None = None, device: str | None = None,
                 dist: Dist | None = None):
        self.env = env
        self.config = config
        self.dist = dist
        self.prior = prior
        self.device = bridge.learner_device(device)
        torch.manual_seed(config.seed)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed)
        features_dim = env.obs_dim if config.density_on == "obs" else len(env.coordinate_names)
        self.model = density.make(config.density, features_dim, **dict(config.density_hparams),
                                  lr=config.lr, batch_size=config.batch_size).to(self.device)
        # A model fitted by its own solver (the grid's counts, the Gaussian's moments) takes no minibatch
        # updates and carries no optimiser state.
        if not self.model.fits_exactly and (message := few_updates_warning(config)) is not None:
            warnings.warn(message, stacklevel=2)
        self.optimizer = None if self.model.fits_exactly else density.make_optimizer(self.model)
        # Scored unchecked: invalid candidates (diverged physics) are masked after scoring.
        self._fit_step, self._score = density.fit_step, functools.partial(self.model.log_prob, check_finite=False)
        if compiles_density(config, self.device, self.model):
            if dist is None:  # the data-parallel step holds a collective: eager
                self._fit_step = torch.compile(density.fit_step)
            self._score = torch.compile(functools.partial(self.model.log_prob, check_finite=False))
        self._reduce = None if dist is None else dist.sum
        self._batch_size = None if dist is None else max(1, config.batch_size // dist.world)
        n, k = shard(config.num_states, dist), config.branching  # this process's states

        def branch(state: State, key: jax.Array):
            candidates = replicate(state, k)
            actions = uniform_actions(env, key, n * k)
            nxt = step_in_chunks(env, candidates, actions, config.step_chunk)
            features = nxt.obs if config.density_on == "obs" else env.coordinates(nxt.physics)
            valid = _valid(nxt, config.max_abs_obs) & jnp.all(jnp.isfinite(features), axis=1)
            allowed = valid if prior is None else valid & prior(env, nxt)
            return nxt, actions, valid, allowed, features

        self._branch = jax.jit(branch)
        self._take = jax.jit(lambda st, acts, idx: (take(st, idx), acts[idx], (idx // k).astype(jnp.int32)))
        self._reset = jax.jit(lambda key: env.reset(key, n))

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def run(
        self,
        progress: bool = True,
        log: Callable[[StepStats], None] | None = None,
        on_step: Callable[[int, State], None] | None = None,
    ) -> ExploreResult:
        """Run the T steps (``step``). ``log`` receives each step's statistics, ``on_step`` each step's
        survivors (step number, State); both run on the host after the step. With ``dist``, ``on_step``
        sees this process's N/W survivors, the statistics' weight fields are global (timings local), and
        the returned result is the global one (N states, global ancestry, total interactions) on every
        process."""
        cfg = self.config
        key, key_reset = jax.random.split(jax.random.key(cfg.seed))
        if self.dist is not None:  # each process its own states and actions, from the one seed
            key_reset = jax.random.fold_in(key_reset, self.dist.rank)
        # Committed to the device, like every later state (they come from indices handed over by DLPack,
        # which are committed), so the jitted step sees one signature and compiles once.
        state = jax.device_put(self._reset(key_reset), jax.devices()[0])
        ancestry = Ancestry(initial=state, parents=[], actions=[])
        stats: list[StepStats] = []
        with matmul_precision(cfg.precision, self.device):  # compiled kernels trace lazily, under it
            for t in (bar := tqdm(range(cfg.horizon), desc=f"ChronoGEM {self.env.name}", disable=not progress)):
                key, key_act = jax.random.split(key)
                state, parents, kept_actions, s = self.step(state, key_act, t + 1)
                ancestry.parents.append(parents)
                ancestry.actions.append(kept_actions)
                stats.append(s)
                bar.set_postfix(H=f"{-s.mean_log_prob:.2f}", ess=f"{s.ess:.0f}", beta=f"{s.exponent:.2g}",
                                bad=s.invalid)
                if log is not None:
                    log(s)
                if on_step is not None:
                    on_step(t + 1, state)
        interactions = cfg.horizon * shard(cfg.num_states, self.dist) * cfg.branching
        result = ExploreResult(states=state, ancestry=ancestry, stats=stats, interactions=interactions)
        return result if self.dist is None else gather_result(result, self.dist)

    def step(self, state: State, key: jax.Array, step: int) -> tuple[State, jax.Array, jax.Array, StepStats]:
        """One ChronoGEM step from this process's states: branch, fit, score, weigh, resample. Returns the
        survivors, their parents' indices (N,) among ``state``'s rows (global ones with ``dist``), their
        actions and the step's statistics (one small host read, plus timing synchronisations)."""
        cfg = self.config
        if self.dist is not None:
            key = jax.random.fold_in(key, self.dist.rank)
        t0 = time.perf_counter()
        candidates, actions, valid, allowed, features = self._branch(state, key)
        obs_t, valid_t, allowed_t = bridge.to_torch((features, valid, allowed))  # obs_t: what the density sees
        jax.block_until_ready(features)
        t1 = time.perf_counter()
        density.fit(self.model, obs_t, mask=valid_t, epochs=cfg.fit_epochs, optimizer=self.optimizer,
                    generator=self.generator, batch_size=self._batch_size,
                    step_fn=self._fit_step if self.dist is None else None, reduce=self._reduce)
        self._sync()
        t2 = time.perf_counter()
        with torch.no_grad():
            safe = torch.where(valid_t[:, None], obs_t, self.model.loc.expand_as(obs_t))
            log_prob = density.log_prob_batched(self.model, safe, cfg.score_chunk, fn=self._score)
        self._sync()
        t3 = time.perf_counter()
        if self.dist is not None:  # from here on the weights are over all W*N*K candidates
            log_prob, valid_t, allowed_t = gather_scores(log_prob, valid_t, allowed_t, self.dist)
        beta = weight_exponent(log_prob, allowed_t, cfg)
        logw = log_weights(log_prob, allowed_t, cfg, beta)
        summary = WeightSummary(*WeightSummary.pack(log_prob, valid_t, allowed_t, logw, beta).tolist())
        if summary.allowed == 0:
            raise RuntimeError(f"ChronoGEM step {step}: every one of the {log_prob.shape[0]} candidates was "
                               f"excluded ({int(summary.invalid)} diverged, {int(summary.rejected)} rejected by "
                               f"the prior); nothing to resample")
        idx_t = resample(logw, cfg.num_states, cfg.resampling, self.generator)
        if self.dist is None:
            state, kept_actions, parents = self._take(candidates, actions, bridge.to_jax(idx_t.to(torch.int32)))
        else:
            state, kept_actions, parents = self._take_global(candidates, actions, idx_t)
        jax.block_until_ready(state.obs)
        t4 = time.perf_counter()
        stats = StepStats(step, summary.mean_log_prob, summary.ess, summary.max_weight, int(summary.invalid),
                          int(summary.rejected), t1 - t0, t2 - t1, t3 - t2, t4 - t3, exponent=summary.exponent,
                          distinct=len(distinct_rows(bridge.to_torch(state.obs))), log_prob_std=summary.log_prob_std)
        return state, parents, kept_actions, stats

    def _take_global(self, candidates: State, actions: jax.Array, idx: torch.Tensor):
        """This process's survivors of the global draw ``idx`` (N,), fetched from their owners, their
        actions, and their parents as global indices among the previous step's N survivors."""
        state, kept_actions = take_global((candidates, actions), idx, self.dist)
        parents = bridge.to_jax((my_draws(idx, self.dist) // self.config.branching).to(torch.int32))
        return state, kept_actions, parents
