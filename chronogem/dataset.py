"""Goal datasets on disk: the states an explorer ends with, everything needed to replay or render them,
and where they came from.

Format (``.npz``, an uncompressed zip of numpy arrays, readable without this library):

- ``obs`` (N, obs_dim) float32: the final observations (the goals);
- ``physics/<name>`` (N, ...): the full physics state of each goal (the maze: ``pos``; the bodies: ``qpos``,
  ``qvel``, ``qacc_warmstart``), so a goal can be rendered or simulated from;
- optionally the ancestry, to rebuild each goal's trajectory: ``ancestry/initial/<name>`` and
  ``ancestry/initial_obs`` (the N initial states), ``ancestry/parents`` (T, N) int32 and
  ``ancestry/actions`` (T, N, action_dim) (see ``chronogem.explorer.Ancestry``);
- ``meta``: a JSON string with ``format`` ("chronogem.goals/1"), ``env``, ``env_overrides``, ``method``,
  ``config``, ``seed``, ``interactions``, ``versions`` (library versions) and free-form ``extra``.

Files are written to a temporary name in the same folder and renamed, so an interrupted write never
leaves a partial dataset under the final name.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import json
import os
import zipfile
from typing import Any

import numpy as np
import torch

from chronogem import envs
from chronogem.files import atomic_file, tuplify

FORMAT = "chronogem.goals/1"


@dataclasses.dataclass
class GoalSet:
    """A loaded dataset: torch tensors and the metadata."""

    obs: torch.Tensor  # (N, obs_dim)
    physics: dict[str, torch.Tensor]  # each (N, ...)
    meta: dict[str, Any]
    ancestry: dict[str, Any] | None = None  # "initial" (dict), "initial_obs", "parents", "actions" as tensors
    source: str | None = None  # the file it was read from (``load_goals``): what a run records as its input

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def env(self) -> str:
        return self.meta["env"]

    def subset(self, idx: torch.Tensor) -> "GoalSet":
        """The goals at ``idx`` (ancestry dropped: it indexes the whole population)."""
        return GoalSet(self.obs[idx], {k: v[idx] for k, v in self.physics.items()}, dict(self.meta), None, self.source)


def library_versions() -> dict[str, str]:

    out = {}
    for name in ("chronogem", "torch", "jax", "jaxlib", "mujoco", "mujoco-mjx", "nflows", "numpy", "gymnasium"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def save_goals(
    path: str,
    *,
    env: str,
    obs: Any,
    physics: dict[str, Any],
    method: str,
    config: dict[str, Any],
    seed: int,
    interactions: int,
    env_overrides: dict[str, Any] | None = None,
    ancestry: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a goal dataset atomically (see the module docstring for the layout). Array arguments may be
    numpy, JAX or torch arrays."""
    obs = np.asarray(obs, np.float32)
    if obs.ndim != 2:
        raise ValueError(f"obs must be (N, obs_dim), got shape {obs.shape}")
    arrays: dict[str, np.ndarray] = {"obs": obs}
    for k, v in physics.items():
        v = np.asarray(v)
        if v.shape[0] != obs.shape[0]:
            raise ValueError(f"physics/{k} has {v.shape[0]} rows for {obs.shape[0]} goals")
        arrays[f"physics/{k}"] = v
    if ancestry is not None:
        for k, v in ancestry["initial"].items():
            arrays[f"ancestry/initial/{k}"] = np.asarray(v)
        arrays["ancestry/initial_obs"] = np.asarray(ancestry["initial_obs"], np.float32)
        arrays["ancestry/parents"] = np.asarray(ancestry["parents"], np.int32)
        arrays["ancestry/actions"] = np.asarray(ancestry["actions"], np.float32)
    meta = {
        # the env's identity: an engine choice (MJX, MuJoCo C) is not part of what the goals are
        "format": FORMAT, "env": env, "env_overrides": envs.identity_overrides(env_overrides), "method": method,
        "config": config, "seed": seed, "interactions": int(interactions), "num_goals": int(obs.shape[0]),
        "versions": library_versions(), "extra": extra or {},
    }
    arrays["meta"] = np.asarray(json.dumps(meta, default=str))
    atomic_file(path, lambda f: np.savez(f, **arrays), mode="wb")


def load_goals(path: str, env: str | None = None, device: str | torch.device = "cpu",
               with_ancestry: bool = False) -> GoalSet:
    """Read a dataset written by ``save_goals``. ``env``, if given, must match the dataset's env, and the
    goals must have its observation width (``chronogem.envs.obs_dim`` with the file's env overrides; no env
    is built). A missing file is a FileNotFoundError; a corrupt or foreign file (a renamed .npy, one
    holding pickled objects), a mismatched env, or arrays of the wrong shape or dtype or holding NaN or inf
    are a ValueError of one line naming the file and the problem."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"goal dataset {path!r} does not exist")
    if os.path.isdir(path):
        raise ValueError(f"goal dataset {path!r} is a folder, not a goal file (an .npz written by `chronogem "
                         f"explore` or a baseline)")
    with open(path, "rb") as f:  # np.load reads a .npy or a pickle too, as something else entirely
        magic = f.read(6)
    if magic == b"\x93NUMPY":
        raise ValueError(f"{path}: a single .npy array, not a chronogem goal dataset (an .npz archive)")
    if not magic.startswith(b"PK"):
        raise ValueError(f"{path}: not a chronogem goal dataset (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError as err:  # numpy's refusal of pickled object arrays, a malformed array header, ...
        if "allow_pickle" in str(err):
            raise ValueError(f"{path}: holds pickled Python objects (object arrays), which are never loaded; "
                             f"a goal dataset holds numbers only") from err
        raise ValueError(f"{path}: corrupt or unreadable goal dataset ({err})") from err
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as err:
        raise ValueError(f"{path}: corrupt or unreadable goal dataset ({type(err).__name__}: {err})") from err
    if "meta" not in arrays or "obs" not in arrays:
        raise ValueError(f"{path}: not a chronogem goal dataset (no meta/obs arrays)")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: corrupt or unreadable goal dataset (meta: {err})") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{path}: unknown goal-dataset format {found!r} (expected {FORMAT})")
    if env is not None and meta.get("env") != env:
        raise ValueError(f"{path}: this goal dataset is for env {meta.get('env')!r}, not {env!r}")
    _check_arrays(path, arrays, meta, env)
    t = lambda a: torch.as_tensor(a, device=device)  # noqa: E731
    physics = {k[len("physics/"):]: t(v) for k, v in arrays.items() if k.startswith("physics/")}
    ancestry = None
    if with_ancestry and "ancestry/parents" in arrays:
        ancestry = {
            "initial": {k[len("ancestry/initial/"):]: t(v) for k, v in arrays.items() if k.startswith("ancestry/initial/")},
            "initial_obs": t(arrays["ancestry/initial_obs"]),
            "parents": t(arrays["ancestry/parents"]),
            "actions": t(arrays["ancestry/actions"]),
        }
    return GoalSet(t(arrays["obs"]), physics, meta, ancestry, path)


def distinct_rows(x: torch.Tensor) -> torch.Tensor:
    """(m,) increasing indices of the first occurrence of each distinct row of ``x`` (n, ...): the rows
    without their exact copies, in their original order. ChronoGEM's resampling keeps several copies of one
    state: as goals they are wasted, and as samples of a continuous distribution they are artefacts (a copy
    on both sides of a train/held-out split is a held-out point the model has seen, and a copy is its own
    nearest neighbour at distance 0)."""
    if x.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64, device=x.device)
    _, inverse = torch.unique(x.reshape(x.shape[0], -1), dim=0, return_inverse=True)
    first = torch.full((int(inverse.max()) + 1,), x.shape[0], dtype=torch.int64, device=x.device)
    first.scatter_reduce_(0, inverse, torch.arange(x.shape[0], device=x.device), reduce="amin")
    return first.sort().values


def _check_arrays(path: str, arrays: dict[str, np.ndarray], meta: dict[str, Any], env: str | None) -> None:
    """The shapes, dtypes and finiteness ``load_goals`` promises: obs (N >= 1, obs_dim) floating point and
    finite, of the width of ``env`` (else of the file's env, if registered); every physics array N rows
    of finite numbers; the ancestry, if any, (T, N) parents indexing the N states and (T, N, ...) actions."""
    obs = arrays["obs"]
    if obs.ndim != 2 or obs.shape[0] < 1 or obs.shape[1] < 1:
        raise ValueError(f"{path}: obs must be a 2-D array (goals, obs_dim) with at least one goal, got shape "
                         f"{obs.shape}")
    if not np.issubdtype(obs.dtype, np.floating):
        raise ValueError(f"{path}: obs must be floating point, got dtype {obs.dtype}")
    env = env if env is not None else meta.get("env")
    if env in envs.NAMES:
        overrides = tuplify(dict(meta.get("env_overrides") or {}))
        try:
            width = envs.obs_dim(env, **overrides)
        except ValueError as err:
            raise ValueError(f"{path}: the goal set's env overrides do not build env {env!r}: {err}") from None
        if obs.shape[1] != width:
            raise ValueError(f"{path}: obs has {obs.shape[1]} columns, but env {env!r} observes {width}")
    n = obs.shape[0]
    for name, a in arrays.items():
        if name != "obs" and not name.startswith(("physics/", "ancestry/")):
            continue
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{path}: {name} must hold real numbers, got dtype {a.dtype}")
        axis = 1 if name in ("ancestry/parents", "ancestry/actions") else 0  # those are (steps, N, ...)
        if a.ndim <= axis or a.shape[axis] != n:
            raise ValueError(f"{path}: {name} has shape {a.shape}, not {n} goals along axis {axis}")
        if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
            bad = int((~np.isfinite(a)).sum())
            raise ValueError(f"{path}: {name} holds NaN or inf ({bad} of its {a.size} entries)")
    parents = arrays.get("ancestry/parents")
    if parents is not None and (parents.ndim != 2 or not np.issubdtype(parents.dtype, np.integer)
                                or parents.min(initial=0) < 0 or parents.max(initial=0) >= n):
        raise ValueError(f"{path}: ancestry/parents must be (steps, {n}) integers in [0, {n})")


def split(goals: GoalSet, num_train: int = 4096, num_eval: int = 128, seed: int = 0) -> tuple[GoalSet, GoalSet]:
    """Disjoint random train and evaluation goal sets (the paper: 4096 / 128), drawn from the set's distinct
    states (``distinct_rows`` of the observations), so that no goal is trained on twice and no evaluation
    goal is a copy of a training goal."""
    distinct = distinct_rows(goals.obs)
    n = len(distinct)
    if num_train + num_eval > n:
        raise ValueError(f"cannot split {n} distinct goals (of {len(goals)}) into {num_train} train + {num_eval} eval")
    perm = distinct[torch.randperm(n, generator=torch.Generator().manual_seed(seed)).to(distinct.device)]
    return goals.subset(perm[:num_train]), goals.subset(perm[num_train : num_train + num_eval])
