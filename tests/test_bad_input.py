"""Bad input, the way a new user gives it: every wrong value is refused before any work with one clear line.

The command lines (``chronogem explore|compare``, ``c3po train|evaluate|imitate|render``) are called through
their ``main(argv)``: each bad input must give exit status 2 and exactly one line on stderr, starting with
``error:`` and naming the option, field or file, with no traceback; nothing may be built or compiled first
(building an MJX body, the Explorer's and the Trainer's runs, the comparison's methods and the expert's
training are replaced by failures). ``--debug`` and CHRONOGEM_DEBUG show the traceback instead, and a few
cases run the real entry points as subprocesses. The Python API cases check the
exception type and that the message is one line naming the field or file. The cases include every example
of issue 21.
"""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from typing import Any, Callable

import numpy as np
import pytest
import torch

from chronogem import dataset, density, envs, errors, validate

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# A torch device that does not exist here: no CUDA at all on a CPU build, else one past the last GPU.
NO_DEVICE = "cuda" if not torch.cuda.is_available() else f"cuda:{torch.cuda.device_count()}"


# -- the files the cases read ------------------------------------------------------------------------------
def _maze_obs(n: int, seed: int = 0) -> np.ndarray:
    """(n, 2) points around the default maze's start (50, 0), all in free space."""
    return (np.asarray([50.0, 0.0]) + np.random.default_rng(seed).uniform(-5, 5, (n, 2))).astype(np.float32)


def _goals(path: str, obs: np.ndarray, env: str = "maze", physics: dict | None = None, **kw: Any) -> str:
    dataset.save_goals(path, env=env, obs=obs, physics={"pos": obs} if physics is None else physics,
                       method="test", config={}, seed=0, interactions=0, **kw)
    return path


def _raw_npz(path: str, env: str = "maze", **arrays: Any) -> str:
    """An .npz with a goal dataset's meta but arrays that ``save_goals`` would never write."""
    meta = json.dumps({"format": dataset.FORMAT, "env": env, "env_overrides": {}})
    np.savez(path, meta=np.asarray(meta), **arrays)
    return path


def _policy(folder: str, env: str) -> str:
    """A C3PO policy folder (policy.pt of an untrained actor) for ``env``, written without training."""
    from c3po.policy import POLICY_FILE, POLICY_FORMAT
    from chronogem.agents import Actor, RunningNorm

    if env == "maze":
        obs_dim, low, high = 2, -torch.ones(2), torch.ones(2)
    else:
        from chronogem.envs.locomotion import BODIES, build_model

        model = build_model(BODIES[env])
        obs_dim = envs.obs_dim(env)
        low, high = (torch.as_tensor(model.actuator_ctrlrange[:, i], dtype=torch.float32) for i in (0, 1))
    actor = Actor(2 * obs_dim, low.numel(), (16,), low, high)
    os.makedirs(folder, exist_ok=True)
    torch.save({"format": POLICY_FORMAT, "env": env, "env_overrides": {}, "obs_dim": obs_dim,
                "action_dim": low.numel(), "hidden": (16,), "normalize_obs": True, "obs_clip": 10.0,
                "action_low": low, "action_high": high, "actor": actor.state_dict(),
                "obs_norm": RunningNorm(2 * obs_dim).state_dict(), "eps": 1.0, "env_steps": 0},
               os.path.join(folder, POLICY_FILE))
    return folder


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = str(tmp_path_factory.mktemp("bad_input"))
    p = lambda name: os.path.join(d, name)  # noqa: E731
    obs = _maze_obs(64)
    nan = obs.copy()
    nan[:] = np.nan
    inf_physics = obs.copy()
    inf_physics[3, 0] = np.inf
    np.save(p("array.npy"), obs)
    os.replace(p("array.npy"), p("renamed.npz"))
    with open(p("pickle.npz"), "wb") as f:
        pickle.dump({"obs": obs}, f)
    with open(p("not_a_policy.pt"), "wb") as f:
        f.write(b"not a torch file")
    return {
        "dir": d,
        "goals": _goals(p("goals.npz"), obs),
        "nan": _goals(p("nan.npz"), nan),
        "wide": _goals(p("wide.npz"), np.zeros((64, 3), np.float32)),
        "one_d": _raw_npz(p("one_d.npz"), obs=obs[:, 0]),
        "renamed_npy": p("renamed.npz"),
        "pickled_objects": _raw_npz(p("objects.npz"), obs=np.array([{"x": 1}] * 4, dtype=object)),
        "pickle": p("pickle.npz"),
        "inf_physics": _goals(p("inf_physics.npz"), obs, physics={"pos": inf_physics}),
        "hopper_goals": _goals(p("hopper.npz"), np.zeros((64, 12), np.float32), env="hopper",
                               physics={"qpos": np.zeros((64, 6))}),
        "hopper_narrow": _raw_npz(p("hopper_narrow.npz"), env="hopper", obs=np.zeros((64, 2), np.float32)),
        "no_ancestry": _goals(p("no_ancestry.npz"), np.zeros((64, 12), np.float32), env="hopper",
                              physics={"qpos": np.zeros((64, 6))}),
        "missing": p("missing.npz"),
        "maze_policy": _policy(p("maze_policy"), "maze"),
        "hopper_policy": _policy(p("hopper_policy"), "hopper"),
        "not_a_policy": p("not_a_policy.pt"),
        "out": p("out"),
    }


# -- the command lines -------------------------------------------------------------------------------------
# (tool, argv with {file} placeholders, words the error line must hold). Every case is refused before work.
CLI_CASES: list[tuple[str, str, tuple[str, ...]]] = [
    # chronogem explore: the silently accepted values and its tracebacks
    ("chronogem", "explore --temperature nan", ("temperature", "finite")),
    ("chronogem", "explore --temperature -1", ("temperature", "> 0")),
    ("chronogem", "explore --max-log-weight-ratio -10", ("max_log_weight_ratio",)),
    ("chronogem", "explore --density-hparams hidden_features=0", ("density_hparams", "hidden_features")),
    ("chronogem", "explore --density-hparams num_layers=abc", ("density_hparams", "num_layers", "'abc'")),
    ("chronogem", "explore --density-hparams layers=3", ("density_hparams", "layers")),
    ("chronogem", "explore --density-hparams lr=1", ("density_hparams", "lr")),
    ("chronogem", "explore --env-overrides start_noise=-5", ("start_noise", ">= 0")),
    ("chronogem", "explore --env-overrides wals=[]", ("override", "wals")),
    ("chronogem", "explore --env-overrides collision=slide", ("collision", "'stay'")),
    ("chronogem", "explore --env-overrides foo", ("--env-overrides", "name=value")),
    ("chronogem", "explore --score-chunk 0", ("score_chunk",)),
    ("chronogem", "explore --num-states 0", ("num_states", ">= 1")),
    ("chronogem", "explore --branching 0", ("branching",)),
    ("chronogem", "explore --horizon -1", ("horizon",)),
    ("chronogem", "explore --lr 0", ("lr", "> 0")),
    ("chronogem", "explore --batch-size 0", ("batch_size",)),
    ("chronogem", "explore --fit-epochs 0", ("fit_epochs",)),
    ("chronogem", "explore --min-ess-fraction 1.5", ("min_ess_fraction", "(0, 1]")),
    ("chronogem", "explore --max-abs-obs inf", ("max_abs_obs",)),
    ("chronogem", "explore --density kde", ("density", "unknown density model")),
    ("chronogem", f"explore --device {NO_DEVICE}", ("device", NO_DEVICE)),
    ("chronogem", "explore --num-states abc", ("--num-states", "invalid int value")),
    ("chronogem", "explore --resampling stratified", ("--resampling", "invalid choice")),
    ("chronogem", "explore --no-such-option 1", ("unrecognized arguments", "--no-such-option")),
    ("chronogem", "explore --env pong", ("unknown env 'pong'",)),
    ("chronogem", "explore --env hopper --env-overrides iterations=-3", ("iterations", ">= 1")),
    # chronogem compare
    ("chronogem", "compare --num-states 0", ("num_states",)),
    ("chronogem", "compare --seeds 0", ("seeds", ">= 1")),
    ("chronogem", "compare --methods ppo", ("method", "ppo")),
    ("chronogem", "compare --interactions -5", ("interactions",)),
    ("chronogem", "compare --measure-states 0", ("measure_states",)),
    ("chronogem", "compare --entropy-epochs 0", ("epochs",)),
    ("chronogem", f"compare --measure-device {NO_DEVICE}", ("measure_device", NO_DEVICE)),
    ("chronogem", "compare --temperature nan", ("temperature",)),
    # c3po train: the values, then the goal file
    ("c3po", "train --env maze --goals {goals} --gamma 5 --tau 2", ("gamma", "[0, 1)")),
    ("c3po", "train --env maze --goals {goals} --tau 2", ("tau", "(0, 1]")),
    ("c3po", "train --env maze --goals {goals} --updates-per-step -1", ("updates_per_step", ">= 0")),
    ("c3po", "train --env maze --goals {goals} --batch-size 100000 --buffer-size 65536", ("buffer_size", "batch_size")),
    ("c3po", "train --env maze --goals {goals} --hidden 0", ("hidden", "integers >= 1")),
    ("c3po", "train --env maze --goals {goals} --steps -5", ("total_env_steps",)),
    ("c3po", "train --env maze --goals {goals} --num-envs 0", ("num_envs",)),
    ("c3po", "train --env maze --goals {goals} --lr -1e-3", ("lr",)),
    ("c3po", "train --env maze --goals {goals} --eps-threshold 1.5", ("eps_threshold",)),
    ("c3po", "train --env maze --goals {goals} --eps-multiplier 0", ("eps_multiplier",)),
    ("c3po", "train --env maze --goals {goals} --success-window 0.5", ("success_window",)),
    ("c3po", "train --env maze --goals {goals} --eval-eps -1", ("eval_eps",)),
    ("c3po", "train --env maze --goals {goals} --log-every 0", ("log_every",)),
    ("c3po", "train --env maze --goals {goals} --update-mode fast", ("update_mode", "'eager'")),
    ("c3po", "train --env maze --goals {goals} --precision fp8", ("precision",)),
    ("c3po", "train --env maze --goals {goals} --initial-eps 0", ("initial_eps",)),
    ("c3po", "train --env maze --goals {goals} --hidden abc", ("--hidden", "comma-separated")),
    ("c3po", "train --env maze --goals {goals} --env-overrides collision=stop", ("env overrides", "collision")),
    ("c3po", "train --env maze --goals {goals} --env-overrides start_noise", ("--env-overrides", "name=value")),
    ("c3po", "train --env maze --goals {goals} --num-train-goals 8 --num-eval-goals 4 --device " + NO_DEVICE,
     ("device", NO_DEVICE)),
    ("c3po", "train --env maze --goals {goals} --resume", ("checkpoint", "nothing to resume")),
    ("c3po", "train --env maze --goals {nan}", ("nan.npz", "NaN")),
    ("c3po", "train --env maze --goals {wide}", ("wide.npz", "3 columns", "observes 2")),
    ("c3po", "train --env maze --goals {one_d}", ("one_d.npz", "2-D")),
    ("c3po", "train --env maze --goals {renamed_npy}", ("renamed.npz", ".npy")),
    ("c3po", "train --env maze --goals {pickled_objects}", ("objects.npz", "pickled")),
    ("c3po", "train --env maze --goals {pickle}", ("pickle.npz", "not an .npz")),
    ("c3po", "train --env maze --goals {inf_physics}", ("inf_physics.npz", "physics/pos", "inf")),
    ("c3po", "train --env maze --goals {missing}", ("missing.npz", "does not exist")),
    ("c3po", "train --env maze --goals {hopper_goals}", ("hopper.npz", "'hopper', not 'maze'")),
    ("c3po", "train --env pong --goals {goals}", ("unknown env 'pong'",)),
    # c3po evaluate
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={nan} --whole-file", ("nan.npz", "NaN")),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --num-eps 1", ("num_eps",)),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --episode-length 0",
     ("episode_length",)),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --eps-min -1", ("eps_min",)),
    ("c3po", "evaluate --env maze --policies a={not_a_policy} --eval-goals g={goals}", ("not_a_policy.pt",)),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --seeds 0", ("--seeds",)),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --entropy-epochs 0",
     ("epochs",)),
    # c3po imitate and render
    ("c3po", "imitate --env hopper --policy {hopper_policy} --train-expert-steps -5 --out {out}",
     ("total_env_steps",)),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --train-expert-steps 100 --expert-num-envs 0 "
     "--out {out}", ("num_envs",)),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --goals {no_ancestry} --out {out}",
     ("no_ancestry.npz", "ancestry")),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --goals {hopper_narrow} --out {out}",
     ("hopper_narrow.npz", "observes 12")),
    ("c3po", f"imitate --env hopper --policy {{hopper_policy}} --expert {{dir}} --device {NO_DEVICE} --out {{out}}",
     ("device", NO_DEVICE)),
    ("c3po", "imitate --env hopper --policy {maze_policy} --expert {dir} --out {out}", ("'maze', not 'hopper'",)),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {nan} --out {out}", ("nan.npz", "'maze'")),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {hopper_narrow} --out {out}",
     ("hopper_narrow.npz",)),
    ("c3po", "render --env hopper --policy {missing} --goals {hopper_goals} --out {out}", ("no C3PO policy",)),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {hopper_goals} --num-goals 0 --out {out}",
     ("--num-goals",)),
    # issue 27: a folder for a goal file, outputs under a file, a zero budget, list values
    ("c3po", "train --env maze --goals {dir}", ("is a folder, not a goal file",)),
    ("c3po", "train --env maze --goals {goals} --out {goals}/sub", ("--out", "goals.npz is a file, not a folder")),
    ("chronogem", "explore --out {goals}/sub", ("--out", "is a file, not a folder")),
    ("chronogem", "compare --out {goals}/sub", ("--out", "is a file, not a folder")),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --whole-file --out {goals}/sub",
     ("--out", "is a file")),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --budget 0 --out {out}",
     ("--budget", ">= 1")),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --steps 0 --out {out}", ("--steps",)),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --eps -1 --out {out}", ("--eps", "> 0")),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --out {goals}/sub", ("--out", "a file")),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {hopper_goals} --out {goals}/sub",
     ("--out", "a file")),
    ("chronogem", "explore --env-overrides start=[500,500]", ("MazeConfig.start = (500, 500)", "free space")),
    ("chronogem", "explore --env-overrides start=(500,500)", ("--env-overrides", "a list must be JSON")),
]


@pytest.fixture
def nothing_is_built(monkeypatch: pytest.MonkeyPatch) -> None:
    """Building an MJX body, running an explorer, a comparison's methods, a C3PO training or an expert's
    fails the test: every case must be refused before. (The maze is a few numpy arrays and compiles
    nothing until it runs, so building it stays allowed.)"""
    from c3po import cli, imitation, train
    from chronogem import compare, explorer
    from chronogem.envs import locomotion

    def no_work(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("work started before the input was refused")

    monkeypatch.setattr(locomotion.Locomotion, "__init__", no_work)
    monkeypatch.setattr(explorer.Explorer, "run", no_work)
    monkeypatch.setattr(train.Trainer, "run", no_work)
    monkeypatch.setattr(compare, "RUNNERS", {m: no_work for m in compare.METHODS})
    monkeypatch.setattr(cli, "train_expert", no_work)
    monkeypatch.setattr(cli, "imitation_study", no_work)
    monkeypatch.setattr(imitation, "expert_trajectory", no_work)
    monkeypatch.delenv(errors.DEBUG_VARIABLE, raising=False)


def _run_main(tool: str, argv: list[str]) -> int:
    from c3po.cli import main as c3po_main
    from chronogem.cli import main as chronogem_main

    try:
        return (chronogem_main if tool == "chronogem" else c3po_main)(argv)
    except SystemExit as exit:  # argparse's usage errors
        return int(exit.code)


@pytest.mark.parametrize("tool, argv, words", CLI_CASES, ids=[f"{t} {a}"[:90] for t, a, _ in CLI_CASES])
@pytest.mark.usefixtures("nothing_is_built")
def test_cli_refuses_bad_input_with_one_line(tool: str, argv: str, words: tuple[str, ...], files: dict[str, str],
                                             capsys: pytest.CaptureFixture) -> None:
    argv = argv.format(**files).split()
    if "--out" not in argv:
        argv += ["--out", files["out"]]
    code = _run_main(tool, argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not os.path.exists(files["out"])  # nothing written


def test_the_entry_points_print_one_line_and_show_the_traceback_when_asked(files: dict[str, str]) -> None:
    """The real commands, as a user runs them: one line and exit status 2; CHRONOGEM_DEBUG=1 shows the
    traceback instead."""
    env = {**os.environ, "PYTHONPATH": ROOT, errors.DEBUG_VARIABLE: ""}
    out = os.path.join(files["dir"], "subprocess_out")

    def run(module: str, *argv: str, **extra_env: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", module, *argv], capture_output=True, text=True,
                              env={**env, **extra_env}, cwd=ROOT, timeout=300)

    explore = run("chronogem.cli", "explore", "--temperature", "nan", "--out", out)
    assert explore.returncode == 2 and explore.stderr.strip().splitlines() == [
        "error: ExplorerConfig.temperature = nan: must be a finite number > 0"]
    train = run("c3po.cli", "train", "--env", "maze", "--goals", files["nan"], "--out", out)
    assert train.returncode == 2 and len(train.stderr.strip().splitlines()) == 1, train.stderr
    assert train.stderr.startswith(f"error: {files['nan']}: obs holds NaN or inf")
    usage = run("c3po.cli", "train", "--env", "maze", "--goals", files["goals"], "--out", out, "--gamma", "high")
    assert usage.returncode == 2 and usage.stderr.strip().splitlines() == [
        "error: argument --gamma: invalid float value: 'high' (see c3po train --help)"], usage.stderr
    by_env = run("c3po.cli", "train", "--env", "maze", "--goals", files["nan"], "--out", out,
                 **{errors.DEBUG_VARIABLE: "1"})
    assert by_env.returncode == 1 and "Traceback" in by_env.stderr and "obs holds NaN" in by_env.stderr
    assert not os.path.exists(out)


DEBUG_CASES = [
    ("chronogem", "explore --temperature nan", validate.ConfigError),
    ("chronogem", "compare --seeds 0", validate.ConfigError),
    ("c3po", "train --env maze --goals {nan}", ValueError),
    ("c3po", "train --env maze --goals {goals} --gamma 5", validate.ConfigError),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --num-eps 1", validate.ConfigError),
    ("c3po", "imitate --env hopper --policy {missing} --expert {dir}", FileNotFoundError),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {nan}", ValueError),
]


@pytest.mark.parametrize("tool, argv, kind", DEBUG_CASES, ids=[f"{t} {a}"[:60] for t, a, _ in DEBUG_CASES])
@pytest.mark.parametrize("how", ["--debug", errors.DEBUG_VARIABLE])
@pytest.mark.usefixtures("nothing_is_built")
def test_debug_shows_the_traceback(tool: str, argv: str, kind: type[Exception], how: str, files: dict[str, str],
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """With --debug (on the subcommand) or CHRONOGEM_DEBUG=1 the error propagates: Python prints its
    traceback."""
    argv = argv.format(**files).split() + ["--out", files["out"]]
    if how == "--debug":
        argv.append("--debug")
    else:
        monkeypatch.setenv(errors.DEBUG_VARIABLE, "1")
    with pytest.raises(kind):
        _run_main(tool, argv)


# -- the Python API ----------------------------------------------------------------------------------------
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
