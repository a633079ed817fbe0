"""Bad input through the Python API: the exception type, and a message of one line naming the field or
file (tests/test_bad_input.py: the command lines)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pytest
import torch

from chronogem import dataset, density, envs, errors, validate
from bad_inputs import NO_DEVICE, _maze_obs, files  # noqa: F401  (files: the fixture)

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _fit(data: Any, **kw: Any) -> Any:
    return density.fit(density.make("gaussian", 2), data, **kw)


def _log_prob(x: Any) -> Any:
    return density.make("gaussian", 2).log_prob(x)


ROWS = torch.randn(64, 2, generator=torch.Generator().manual_seed(0))

# (id, call on the files, exception type, words the message must hold)
API_CASES: list[tuple[str, Callable[[dict], Any], type[Exception], tuple[str, ...]]] = [
    # envs.make, the two and more
    ("maze start outside", lambda f: envs.make("maze", start=(500, 500)), validate.ConfigError,
     ("MazeConfig.start", "free space")),
    ("maze start in a wall", lambda f: envs.make("maze", start=(0.0, 0.0)), validate.ConfigError, ("inside a wall",)),
    ("maze wall outside the square", lambda f: envs.make("maze", walls=((0.0, 0.0, 150.0, 10.0),)),
     validate.ConfigError, ("MazeConfig.walls", "[-100, 100]^2")),
    ("maze wall min > max", lambda f: envs.make("maze", walls=((1.0, 0.0, 0.0, 1.0),)), validate.ConfigError,
     ("min < max",)),
    ("maze room outside", lambda f: envs.make("maze", rooms=(("a", (0.0, 0.0, 101.0, 1.0)),)), validate.ConfigError,
     ("MazeConfig.rooms",)),
    ("maze negative start_noise", lambda f: envs.make("maze", start_noise=-5), validate.ConfigError,
     ("start_noise", ">= 0")),
    ("maze unknown override", lambda f: envs.make("maze", wals=()), validate.UnknownFieldError, ("'wals'", "walls")),
    ("hopper iterations -3", lambda f: envs.make("hopper", iterations=-3), validate.ConfigError,
     ("PhysicsOptions.iterations", ">= 1")),
    ("hopper ls_iterations 0", lambda f: envs.obs_dim("hopper", ls_iterations=0), validate.ConfigError,
     ("ls_iterations",)),
    ("hopper frame_skip 0", lambda f: envs.obs_dim("hopper", frame_skip=0), validate.ConfigError, ("frame_skip",)),
    ("hopper solver pgs", lambda f: envs.obs_dim("hopper", solver="pgs"), validate.ConfigError, ("solver", "'cg'")),
    ("hopper negative noise", lambda f: envs.obs_dim("hopper", qpos_noise=-1.0), validate.ConfigError,
     ("qpos_noise",)),
    # goal files: the NaN, wrong width and 1-D observations, and the damaged files
    ("goals NaN", lambda f: dataset.load_goals(f["nan"], env="maze"), ValueError, ("nan.npz", "NaN")),
    ("goals wrong width", lambda f: dataset.load_goals(f["wide"], env="maze"), ValueError,
     ("wide.npz", "3 columns")),
    ("goals wrong width, env from the file", lambda f: dataset.load_goals(f["wide"]), ValueError, ("observes 2",)),
    ("goals 1-D", lambda f: dataset.load_goals(f["one_d"]), ValueError, ("one_d.npz", "2-D")),
    ("goals renamed .npy", lambda f: dataset.load_goals(f["renamed_npy"]), ValueError, ("renamed.npz", ".npy")),
    ("goals pickled objects", lambda f: dataset.load_goals(f["pickled_objects"]), ValueError,
     ("objects.npz", "pickled")),
    ("goals a pickle", lambda f: dataset.load_goals(f["pickle"]), ValueError, ("pickle.npz", "not an .npz")),
    ("goals inf physics", lambda f: dataset.load_goals(f["inf_physics"]), ValueError, ("physics/pos", "inf")),
    ("goals hopper too narrow", lambda f: dataset.load_goals(f["hopper_narrow"]), ValueError,
     ("hopper_narrow.npz", "2 columns", "observes 12")),
    # density.fit: the empty data, batch sizes, masks, numpy and epochs
    ("fit on numpy", lambda f: _fit(ROWS.numpy()), TypeError, ("numpy.ndarray", "torch.Tensor")),
    ("fit on empty data", lambda f: _fit(torch.zeros(0, 2)), ValueError, ("no rows",)),
    ("fit batch_size 0", lambda f: _fit(ROWS, batch_size=0), ValueError, ("batch_size", ">= 1")),
    ("fit batch_size -4", lambda f: _fit(ROWS, batch_size=-4), ValueError, ("batch_size", "-4")),
    ("fit epochs 0", lambda f: _fit(ROWS, epochs=0), ValueError, ("epochs",)),
    ("fit lr -1", lambda f: _fit(ROWS, lr=-1.0), ValueError, ("lr",)),
    ("fit all-false mask", lambda f: _fit(ROWS, mask=torch.zeros(64, dtype=torch.bool)), ValueError,
     ("mask keeps none of the 64 rows",)),
    ("fit mask of the wrong length", lambda f: _fit(ROWS, mask=torch.ones(10, dtype=torch.bool)), ValueError,
     ("mask", "(64,)")),
    ("fit NaN in a kept row", lambda f: _fit(torch.full((8, 2), float("nan")), mask=torch.ones(8, dtype=torch.bool)),
     ValueError, ("NaN",)),
    ("fit integer data", lambda f: _fit(torch.zeros(8, 2, dtype=torch.long)), ValueError, ("floating point",)),
    ("fit wrong width", lambda f: _fit(torch.zeros(8, 3)), ValueError, ("(batch, 2)",)),
    ("log_prob of numpy", lambda f: _log_prob(np.zeros((3, 2), np.float32)), TypeError, ("numpy.ndarray",)),
    ("log_prob 1-D", lambda f: _log_prob(torch.zeros(2)), ValueError, ("(batch, 2)",)),
    ("log_prob integers", lambda f: _log_prob(torch.zeros(3, 2, dtype=torch.int32)), ValueError, ("int32",)),
    ("log_prob_batched chunk 0", lambda f: density.log_prob_batched(density.make("gaussian", 2), ROWS, 0),
     ValueError, ("batch_size",)),
    ("density dim 2.5", lambda f: density.make("nsf", 2.5), ValueError, ("'nsf'", "dim must be an integer", "2.5")),
    ("density load missing", lambda f: density.load(f["missing"]), FileNotFoundError,
     ("no density model at", "missing.npz")),
    ("density load a folder", lambda f: density.load(f["dir"]), FileNotFoundError, ("(a folder)",)),
    ("goals a folder", lambda f: dataset.load_goals(f["dir"]), ValueError, ("is a folder, not a goal file",)),
    ("log_prob NaN", lambda f: _log_prob(torch.tensor([[0.0, 1.0], [float("nan"), 0.0]])), ValueError,
     ("gaussian", "1 of 2 input rows", "NaN")),
    ("density hidden_features 0", lambda f: density.make("nsf", 2, hidden_features=0), validate.ConfigError,
     ("NSFConfig.hidden_features",)),
    ("density num_layers abc", lambda f: density.make("maf", 2, num_layers="abc"), validate.ConfigError,
     ("MAFConfig.num_layers", "'abc'")),
    ("density lr 0", lambda f: density.make("gaussian", 2, lr=0.0), validate.ConfigError, ("lr", "> 0")),
    ("density unknown hyperparameter", lambda f: density.make("rnade", 2, layers=2), validate.UnknownFieldError,
     ("'layers'",)),
    # configs of the explorer, the metrics and the baselines
    ("explorer temperature inf", lambda f: _explorer_config(temperature=float("inf")), validate.ConfigError,
     ("temperature",)),
    ("explorer branching 0", lambda f: _explorer_config(branching=0), validate.ConfigError, ("branching",)),
    ("explorer systematic typo", lambda f: _explorer_config(resampling="sistematic"), validate.ConfigError,
     ("resampling",)),
    ("entropy train_fraction 1", lambda f: _entropy_config(train_fraction=1.0), validate.ConfigError,
     ("train_fraction", "(0, 1)")),
    ("entropy hparams", lambda f: _entropy_config(hparams=(("num_bins", 0),)), validate.ConfigError,
     ("EntropyConfig.hparams", "num_bins")),
    ("random walk horizon 0", lambda f: _baseline("RandomWalkConfig", horizon=0), validate.ConfigError, ("horizon",)),
    ("rnd obs_clip 0", lambda f: _baseline("RNDConfig", obs_clip=0.0), validate.ConfigError, ("obs_clip",)),
    ("rnd predictor hidden", lambda f: _baseline("RNDConfig", predictor_hidden=(0,)), validate.ConfigError,
     ("predictor_hidden",)),
    ("smm center_decay 1", lambda f: _baseline("SMMConfig", center_decay=1.0), validate.ConfigError,
     ("center_decay", "[0, 1)")),
    ("smm density hparams", lambda f: _baseline("SMMConfig", density_hparams=(("lr", -1.0),)),
     validate.ConfigError, ("density_hparams", "lr")),
    ("compare methods twice", lambda f: _compare_config(methods=("random", "random")), validate.ConfigError,
     ("methods",)),
    # C3PO's configs
    ("c3po gamma 1", lambda f: _c3po_config(gamma=1.0), validate.ConfigError, ("gamma", "[0, 1)")),
    ("c3po tau 0", lambda f: _c3po_config(tau=0.0), validate.ConfigError, ("tau", "(0, 1]")),
    ("c3po buffer below batch", lambda f: _c3po_config(batch_size=512, buffer_size=256), validate.ConfigError,
     ("buffer_size",)),
    ("c3po buffer below one step", lambda f: _c3po_config(num_envs=512, buffer_size=256, batch_size=8),
     validate.ConfigError, ("num_envs",)),
    ("c3po updates_per_step nan", lambda f: _c3po_config(updates_per_step=float("nan")), validate.ConfigError,
     ("updates_per_step",)),
    ("c3po eval_eps empty", lambda f: _c3po_config(eval_eps=()), validate.ConfigError, ("eval_eps",)),
    ("expert num_envs 0", lambda f: _expert_config(num_envs=0), validate.ConfigError, ("ExpertConfig.num_envs",)),
    ("eval num_eps 1", lambda f: _eval_config(num_eps=1), validate.ConfigError, ("num_eps", ">= 2")),
    ("eval seeds empty", lambda f: _eval_config(seeds=()), validate.ConfigError, ("seeds",)),
    ("render width 0", lambda f: _render_config(width=0), validate.ConfigError, ("width",)),
    ("c3po trainer overrides against a set made without", lambda f: _goal_split(f, {"collision": "stop"}),
     ValueError, ("env overrides", "(none)")),
]


def _explorer_config(**kw: Any) -> Any:
    from chronogem.explorer import ExplorerConfig

    return ExplorerConfig(**kw)


def _entropy_config(**kw: Any) -> Any:
    from chronogem.metrics import EntropyConfig

    return EntropyConfig(**kw)


def _baseline(name: str, **kw: Any) -> Any:
    from chronogem import baselines

    return getattr(baselines, name)(**kw)


def _compare_config(**kw: Any) -> Any:
    from chronogem.compare import CompareConfig

    return CompareConfig(**kw)


def _c3po_config(**kw: Any) -> Any:
    from c3po.config import c3po_config

    return c3po_config(**kw)


def _expert_config(**kw: Any) -> Any:
    from c3po.expert import ExpertConfig

    return ExpertConfig(**kw)


def _eval_config(**kw: Any) -> Any:
    from c3po.crossval import EvalConfig

    return EvalConfig(**kw)


def _render_config(**kw: Any) -> Any:
    from c3po.render import RenderConfig

    return RenderConfig(**kw)


def _goal_split(files: dict[str, str], overrides: dict) -> Any:
    from c3po.train import C3POConfig, goal_split

    return goal_split("maze", files["goals"], C3POConfig(num_train_goals=8, num_eval_goals=4), overrides)


@pytest.mark.parametrize("case, call, kind, words", API_CASES, ids=[c[0] for c in API_CASES])
def test_api_refuses_bad_input_by_name(case: str, call: Callable[[dict], Any], kind: type[Exception],
                                       words: tuple[str, ...], files: dict[str, str]) -> None:
    with pytest.raises(kind) as caught:
        call(files)
    message = str(caught.value)
    assert "\n" not in message, message
    for word in words:
        assert word in message, (word, message)


def test_a_policy_refuses_nan_by_name_or_unchecked_gives_nan_for_that_row_only(files: dict[str, str]) -> None:
    """A loaded policy refuses non-finite input, naming which; unchecked (the rollouts that feed it from a
    collector) NaN rows get NaN actions, every other row the action it gets alone."""
    from c3po import load_policy

    policy = load_policy(files["maze_policy"])
    obs, goal = torch.as_tensor(_maze_obs(6, seed=1)), torch.as_tensor(_maze_obs(6, seed=2))
    clean = policy(obs, goal)
    obs[1, 0] = float("nan")
    goal[4, 1] = float("nan")
    with pytest.raises(ValueError, match="C3PO policy for maze: obs and goal hold NaN or inf"):
        policy(obs, goal)
    actions = policy(obs, goal, check_finite=False)
    assert torch.isnan(actions[[1, 4]]).all()
    keep = [0, 2, 3, 5]
    torch.testing.assert_close(actions[keep], clean[keep])
    assert torch.isfinite(clean).all()


def test_errors_run_keeps_the_traceback_of_a_fault_after_the_inputs_were_checked() -> None:
    """A ValueError raised once the command has checked its inputs is a fault of the run, not bad input."""
    import argparse

    def command(args: argparse.Namespace) -> int:
        errors.inputs_checked(args)
        raise ValueError("inside the run")

    with pytest.raises(ValueError, match="inside the run"):
        errors.run(command, argparse.Namespace())
