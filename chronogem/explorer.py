"""ChronoGEM (Algorithm 1 of the paper): N states; at each of T steps branch K uniform actions from each,
fit a density model on the N*K next observations (or their intrinsic coordinates, ``density_on``), and
keep N of them drawn with probability proportional to 1/density. After T steps the N states approximate a
uniform sample of what is reachable in T steps.

Simulation, branching and resampling stay on the device in JAX; only what the density sees goes to torch
and only the N survivor indices come back, both through ``chronogem.bridge``. The jitted step is compiled
once (its shapes never change) and reused for all T steps.

Resampling weights are computed in log space, ``log w = -temperature * log_prob``, optionally bounded
(``max_log_weight_ratio``). A candidate whose physics holds NaN/inf or whose observation leaves
``max_abs_obs`` gets zero weight (an inverse-density resampler would otherwise love such outliers), is
counted, is never fitted on and never survives; so is a candidate that the optional prior rejects.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import shutil
import time
import warnings
from typing import Any, Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import torch
from tqdm import tqdm

from chronogem import bridge, density, envs, validate
from chronogem.dataset import distinct_rows, save_goals
from chronogem.density.base import num_minibatches
from chronogem.distributed import Dist, gather_scores, gather_tree, my_draws, shard, take_global
from chronogem.envs import Env, State, replicate, rollout, take, uniform_actions
from chronogem.precision import matmul_precision
from chronogem.resampling import resample, tempered_exponent

Prior = Callable[[Env, State], jax.Array]  # (env, candidate states) -> (num,) bool, true = allowed


@dataclasses.dataclass(frozen=True)
class ExplorerConfig:
    """ChronoGEM's settings. The defaults are the paper's for the bodies (on a GPU)."""

    num_states: int = 2**17
    """N: states kept after each step (>= 1)."""

    branching: int = 4
    """K: uniform random actions tried from each state per step (>= 1)."""

    horizon: int = 128
    """T: steps (>= 1)."""

    density: str = "nsf"
    """Density model name (chronogem.density.NAMES)."""

    density_on: Literal["obs", "coordinates"] = "obs"
    """What the density is fitted on: the observations (the paper), or ``Env.coordinates`` (the bodies'
    generalised positions, a free or ball joint's orientation as a rotation vector; the maze: its point),
    since the bodies' observations lie on a lower-dimensional manifold, where a density is ill-posed."""

    density_hparams: tuple[tuple[str, object], ...] = (("hidden_features", 512), ("num_layers", 8), ("backend", "zuko"))
    """Hyperparameters of the density model, as (name, value) pairs, checked against its config (lr and
    batch_size are this config's own fields, not hyperparameters here). The default is NSF at the paper's size
    (8 layers of [512, 512]) from zuko: compiled on an H100 it trains 7x faster than nflows' NSF eager and
    scores 2^19 states in 0.09 s against 2.2 s, at a held-out log-likelihood no worse (density_speed_gpu*)."""

    lr: float = 3e-5
    """Learning rate of the density model (Adam, the same optimiser throughout the run; > 0)."""

    batch_size: int = 2**11
    """Minibatch size of the density fit (>= 1)."""

    fit_epochs: int = 1
    """Passes over the N*K candidates per step (the paper: 1; >= 1), warm-started from the previous step."""

    resampling: Literal["multinomial", "systematic"] = "systematic"
    """"systematic" (N evenly spaced points on the weights' CDF: about one child per parent under near-flat
    weights, a parent's K children being adjacent; higher by both entropy estimates on every body,
    docs/bodies.md) or "multinomial" (the paper: N independent draws, which keep families of siblings)."""

    temperature: float = 1.0
    """Resample with probability proportional to density^-temperature (1: the paper's 1/density); finite
    and > 0."""

    max_log_weight_ratio: float | None = None
    """If set (> 0), log-weights are clipped to at most this far above their median: bounds how much one
    under-estimated region can take over the population. None: the paper's unbounded weights."""

    min_ess_fraction: float | None = 0.75
    """If set (in (0, 1]), adaptive tempering: each step the weights' exponent is lowered from ``temperature`` just
    enough that their effective sample size stays at least this fraction of the allowed candidates (as in
    adaptive SMC samplers). Exact 1/density weights of a fitted flow whose tails are off put almost all the
    mass on one candidate and the population collapses onto it (ant at the paper's scale ends with every
    state in one cell: benchmarks/results/explore_scale_ant_gpu_paper_weights.*). 0.75: of the rules
    measured (ESS 1/4, 1/2, 3/4, capped exact weights), the one above the random walk by both entropy
    estimates on every body (docs/bodies.md). None: the paper's fixed exponent."""

    max_abs_obs: float = 1e3
    """A candidate with any |observation| above this (> 0) is treated as diverged physics."""

    score_chunk: int = 2**16
    """States scored per log_prob call (bounds memory; >= 1)."""

    compile_density: bool | None = None
    """torch.compile the density fit step and scoring: None on a GPU only, True on a CPU too (where a C++
    compiler is found: inductor needs one; else a warning, and eager), False never. nflows' NSF: on a CPU
    only (not yet measured compiled on a GPU, where nflows' own spline failed: docs/performance.md)."""

    precision: str = "tf32"
    """The density model's float32 matrix products on a GPU, held by ``run`` (``chronogem.precision``): tf32
    (TF32 tensor cores; density_speed.py measured with it) or fp32 (torch's default). A CPU: float32."""

    seed: int = 0
    """Seed of the JAX key (reset, actions, resampling offsets) and of torch (model init, minibatches);
    >= 0."""

    def __post_init__(self) -> None:
        validate.integer_at_least(self, 1, "num_states", "branching", "horizon", "batch_size", "fit_epochs",
                                  "score_chunk")
        validate.integer_at_least(self, 0, "seed")
        validate.positive(self, "lr", "temperature", "max_abs_obs")
        validate.one_of(self, "resampling", ("multinomial", "systematic"))
        validate.one_of(self, "density_on", ("obs", "coordinates"))
        if self.max_log_weight_ratio is not None:
            validate.positive(self, "max_log_weight_ratio")
        if self.min_ess_fraction is not None:
            validate.in_interval(self, "min_ess_fraction", 0.0, 1.0, closed_low=False)
        validate.one_of(self, "precision", ("fp32", "tf32"))
        validate.require(self, "compile_density", lambda v: v is None or isinstance(v, bool), "true, false or none")
        density.check_fields(self, "density", "density_hparams", lr=self.lr, batch_size=self.batch_size)


def compiles_density(config: ExplorerConfig, device: torch.device, model: Any) -> bool:
    """Whether the explorer compiles its density's fit step and scoring (``ExplorerConfig.compile_density``)."""
    if config.compile_density is False or (device.type == "cuda" and getattr(model.config, "backend", "") == "nflows"):
        return False
    if device.type == "cuda" or config.compile_density is None:
        return device.type == "cuda"
    if not (shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")):
        warnings.warn("compile_density: no C++ compiler found for torch.compile on the CPU; the density runs eagerly")
        return False
    return True


def env_defaults(env_name: str) -> dict[str, object]:
    """``env_name``'s ChronoGEM settings over ExplorerConfig's defaults (``envs.spec(env_name).explorer``)."""
    return dict(envs.spec(env_name).explorer)


def env_config(env_name: str, **given: object) -> ExplorerConfig:
    """``env_name``'s ExplorerConfig: the defaults, then the env's (``env_defaults``), then ``given``."""
    return ExplorerConfig(**{**env_defaults(env_name), **given})


def env_prior(env_name: str, min_torso_height: float | None = None) -> Prior | None:
    """The prior of ``env_name``: a torso above ``min_torso_height`` if given (-inf or below -1e9: none),
    else the env's (``envs.spec(env_name).min_torso_height``), else none."""
    height = min_torso_height if min_torso_height is not None else envs.spec(env_name).min_torso_height
    return torso_above(height) if height is not None and height > -1e9 else None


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


class _WeightSummary(NamedTuple):
    """The numbers one step reads back to the host, in the order they are packed on the device."""

    mean_log_prob: float
    ess: float
    max_weight: float
    invalid: float
    rejected: float
    allowed: float
    exponent: float
    log_prob_std: float

    @staticmethod
    def pack(log_prob: torch.Tensor, valid: torch.Tensor, allowed: torch.Tensor, logw: torch.Tensor,
             beta: torch.Tensor) -> torch.Tensor:
        w, vf = torch.softmax(logw, 0), valid.float()
        mean = (log_prob * vf).sum() / vf.sum().clamp(min=1)
        spread = (((log_prob - mean) * vf) ** 2).sum() / vf.sum().clamp(min=1)
        return torch.stack([mean, 1.0 / (w**2).sum(), w.max(), (~valid).sum().float(),
                            (valid & ~allowed).sum().float(), allowed.sum().float(), beta.float(), spread.sqrt()])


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


@dataclasses.dataclass
class ExploreResult:
    states: State  # the N final states
    ancestry: Ancestry
    stats: list[StepStats]
    interactions: int  # environment steps actually taken: K * N * T


# Below this many minibatch updates per step the flow barely moves from one step to the next. The paper's
# settings give 256 at its N = 2^17 (N*K = 2^19 candidates, minibatch 2048); at N = 2^11 they give 4, with fits
# of about 60 ms a step (benchmarks/results/compare_bodies_gpu_h200_stalled_fits/): a barely trained density.
FEW_FIT_UPDATES = 8


def fit_updates_per_step(config: ExplorerConfig) -> int:
    """Minibatch updates of the density per step: fit_epochs passes over the N*K candidates in minibatches
    of batch_size (chronogem.density.base.num_minibatches). Data-parallel runs split each minibatch across
    processes, so the count is the same."""
    return config.fit_epochs * num_minibatches(config.num_states * config.branching, config.batch_size)


def few_updates_warning(config: ExplorerConfig) -> str | None:
    """A warning when the density gets fewer than FEW_FIT_UPDATES updates a step, else None."""
    updates = fit_updates_per_step(config)
    if updates >= FEW_FIT_UPDATES:
        return None
    return (f"ChronoGEM fits its density with {updates} minibatch update(s) a step (N*K = "
            f"{config.num_states * config.branching} candidates, batch_size {config.batch_size}, fit_epochs "
            f"{config.fit_epochs}, lr {config.lr:g}): the flow will stay barely trained. The defaults are the "
            f"paper's for N = 2^17 (256 updates a step); at this N lower batch_size or raise fit_epochs and lr "
            f"(for example --batch-size 256 --lr 1e-3).")


def weight_exponent(log_prob: torch.Tensor, allowed: torch.Tensor, config: ExplorerConfig) -> torch.Tensor:
    """The exponent beta of this step's weights density^-beta: ``temperature``, or lower under adaptive
    tempering (``min_ess_fraction``). A 0-d tensor on the weights' device."""
    if config.min_ess_fraction is None:
        return torch.tensor(float(config.temperature), device=log_prob.device, dtype=log_prob.dtype)
    score = torch.where(allowed, -log_prob, torch.full_like(log_prob, -math.inf))
    return tempered_exponent(score, allowed, config.temperature, config.min_ess_fraction)


def log_weights(log_prob: torch.Tensor, allowed: torch.Tensor, config: ExplorerConfig,
                beta: torch.Tensor | None = None) -> torch.Tensor:
    """(n,) unnormalised log resampling weights: -beta * log_prob (beta from ``weight_exponent`` unless
    given), bounded if asked, -inf where not allowed."""
    if beta is None:
        beta = weight_exponent(log_prob, allowed, config)
    logw = torch.where(allowed, -beta * log_prob, torch.full_like(log_prob, -math.inf))
    if config.max_log_weight_ratio is not None:
        finite = torch.where(allowed, logw, torch.full_like(logw, math.nan))
        median = torch.nanmedian(finite)
        logw = torch.minimum(logw, median + config.max_log_weight_ratio)
    return logw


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
        if (message := few_updates_warning(config)) is not None:
            warnings.warn(message, stacklevel=2)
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
        self.optimizer = density.make_optimizer(self.model)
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
            nxt = env.step(candidates, actions)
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
        summary = _WeightSummary(*_WeightSummary.pack(log_prob, valid_t, allowed_t, logw, beta).tolist())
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


def torso_above(height: float) -> Prior:
    """A prior keeping only states whose torso is above ``height`` (the paper's humanoid uses 0.8)."""

    def prior(env: Env, state: State) -> jax.Array:
        return env.torso_height(state) > height

    return prior


def replay(env: Env, result: ExploreResult, i: int) -> State:
    """Re-simulate final state ``i`` from its initial state with its recorded actions (one state)."""
    anc = result.ancestry
    start = take(anc.initial, jnp.asarray([anc.lineage(i)[0]]))
    acts = jnp.asarray(anc.trajectory_actions(i))[:, None]  # (T, 1, action_dim)
    return _rollout(env, start, acts)[0]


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
