"""Bad input on the command line, the way a new user gives it: every wrong value is refused before any work
with one clear line.

The command lines (``chronogem explore|compare``, ``c3po train|evaluate|imitate|render``) are called through
their ``main(argv)``: each bad input must give exit status 2 and exactly one line on stderr, starting with
``error:`` and naming the option, field or file, with no traceback; nothing may be built or compiled first
(building an MJX body, the Explorer's and the Trainer's runs, the comparison's methods and the expert's
training are replaced by failures). ``--debug`` and CHRONOGEM_DEBUG show the traceback instead, and a few
cases run the real entry points as subprocesses (tests/test_bad_input_api.py: the Python API's).
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import Any

import pytest

from chronogem import errors, validate
from bad_inputs import NO_DEVICE, ROOT, files  # noqa: F401  (files: the fixture)

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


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
    ("chronogem", "explore --env-overrides collision=bounce", ("collision", "'stay'")),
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
    ("c3po", "train --env maze --goals {goals} --eval-eps -1,abc", ("--eval-eps", "abc")),
    ("c3po", "train --env maze --goals {goals} --lr 0", ("lr", "> 0")),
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
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --entropies g=nan",
     ("--entropies", "finite")),
    ("c3po", "evaluate --env maze --policies a={maze_policy} --eval-goals g={goals} --entropies g=inf",
     ("--entropies", "finite")),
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
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {hopper_goals} --steps 0 --out {out}",
     ("--steps", ">= 1")),
    ("c3po", "render --env hopper --policy {hopper_policy} --goals {hopper_goals} --steps -2 --out {out}",
     ("--steps", ">= 1")),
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
     ("StudyConfig.budget = 0", ">= 1")),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --steps 0 --out {out}", ("StudyConfig.steps = 0",)),
    ("c3po", "imitate --env hopper --policy {hopper_policy} --expert {dir} --eps -1 --out {out}", ("StudyConfig.eps = -1", "> 0")),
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
