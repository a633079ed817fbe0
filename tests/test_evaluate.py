"""C3PO evaluation: success curves, their AUC and EWGA against closed forms; a policy handed each goal's action
sequence reaches every goal while a still or random one reaches none of the far ones; cross-validation of two
tiny trained policies with its report; the CLI's clear errors before anything compiles. All on the compact
maze (no MJX body compiles here)."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import c3po
from c3po import crossval, evaluate, report
from c3po.cli import main
from c3po.config import c3po_config
from c3po.train import Trainer
from chronogem import dataset, envs
from conftest import assert_drawn
from chronogem.options import field_docs
from chronogem.envs import rollout
from chronogem.envs.maze import COMPACT_LAYOUT
from chronogem.metrics import EntropyConfig

START = np.asarray(COMPACT_LAYOUT["start"], np.float32)  # (35, -15), the middle of the 30 x 30 start room
FAST_ENTROPY = EntropyConfig(epochs=5)  # a rough fit: these tests check the plumbing, not the estimate


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _disc(n: int, radius: float, seed: int) -> np.ndarray:
    """(n, 2) points uniform in a disc around the compact start (inside the start room for radius < 15)."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    theta = rng.uniform(0.0, 2 * np.pi, n)
    return (START + np.stack([r * np.cos(theta), r * np.sin(theta)], 1)).astype(np.float32)


def _goal_file(path: str, obs: np.ndarray, env: str = "maze", overrides: dict | None = COMPACT_LAYOUT) -> str:
    dataset.save_goals(path, env=env, obs=obs, physics={"pos": obs}, method="test", config={}, seed=0,
                       interactions=0, env_overrides=overrides)
    return path


# -- closed forms -------------------------------------------------------------------------------------


def test_the_entropy_states_on_coordinates_are_the_goals_own_coordinates(tmp_path) -> None:
    """The maze's intrinsic coordinates are its point, which is also its observation: measured on
    coordinates, an evaluation set's entropy states are the very rows measured on observations, for the
    evaluation split and for the whole file alike. An array has no physics states: refused by name."""
    goals = dataset.load_goals(_goal_file(str(tmp_path / "g.npz"), _disc(300, 10.0, seed=3)))
    env = envs.make("maze", **COMPACT_LAYOUT)
    for entropy_of in ("eval", "file"):
        on_obs = crossval.EvalConfig(num_train_goals=200, num_eval_goals=50, entropy_of=entropy_of,
                                     entropy_max_states=120)
        on_coordinates = dataclasses.replace(on_obs, entropy_on="coordinates")
        chosen, obs_states = crossval.evaluation_states(goals, on_obs)
        chosen_too, coordinate_states = crossval.evaluation_states(goals, on_coordinates, env)
        assert torch.equal(chosen, chosen_too) and chosen.shape == (50, 2)
        assert obs_states.shape == ((50, 2) if entropy_of == "eval" else (120, 2))
        torch.testing.assert_close(coordinate_states, obs_states, rtol=0, atol=0)
    with pytest.raises(ValueError, match="coordinates needs a goal file"):
        crossval.evaluation_states(_disc(10, 1.0, seed=0), on_coordinates, env)
    with pytest.raises(ValueError, match="entropy_on"):
        crossval.EvalConfig(entropy_on="velocities")


def test_success_curve_and_auc_closed_forms() -> None:
    distances = [0.5, 1.0, 2.0, math.inf, math.nan]  # inf / nan: a diverged episode never succeeds
    curve = c3po.success_curve(distances, [0.5, 1.0, 1.5, 3.0, 1e9])
    np.testing.assert_allclose(curve, [0.0, 0.2, 0.4, 0.6, 0.6])  # strict: d < eps

    eps = np.geomspace(1e-2, 1e2, 101)  # 4 decades, 100 equal steps in log(eps)
    assert c3po.auc(eps, np.full(101, 0.3)) == pytest.approx(0.3)
    assert c3po.auc(eps, np.ones(101)) == pytest.approx(1.0) and c3po.auc(eps, np.zeros(101)) == 0.0
    step = (np.arange(101) >= 50).astype(float)  # 0 below eps = 1, 1 from it on
    assert c3po.auc(eps, step) == pytest.approx(50.5 / 100)  # the trapezoid takes half of the jump's step
    # every goal at squared distance exactly 1: success only strictly above eps = 1
    assert c3po.auc(eps, c3po.success_curve(np.ones(7), eps)) == pytest.approx(49.5 / 100)
    # over log(eps): the same step halfway through the decades whatever the grid's absolute scale
    assert c3po.auc(eps * 1e3, step) == pytest.approx(0.505)
    with pytest.raises(ValueError, match="increasing"):
        c3po.auc(eps[::-1], step)
    with pytest.raises(ValueError, match="as many"):
        c3po.auc(eps, step[:-1])

    summary = evaluate.summarize_distances([[0.5, 2.0], [0.5, 0.5]], [1.0, 3.0])
    np.testing.assert_allclose(summary["curve"], [[0.5, 1.0], [1.0, 1.0]])
    np.testing.assert_allclose(summary["curve_mean"], [0.75, 1.0])
    np.testing.assert_allclose(summary["curve_std"], [math.sqrt(0.125), 0.0])  # sample std over 2 seeds
    np.testing.assert_allclose(summary["auc"], [0.75, 1.0])
    assert summary["auc_mean"] == pytest.approx(0.875)


def test_ewga_against_a_hand_computed_example_and_without_overflow() -> None:
    aucs = np.array([[0.2, 0.8], [0.6, 0.4]])
    h = [0.0, math.log(3.0)]  # e^H = 1 and 3: weights 1/4 and 3/4
    np.testing.assert_allclose(c3po.ewga(aucs, h), [0.25 * 0.2 + 0.75 * 0.8, 0.25 * 0.6 + 0.75 * 0.4])
    np.testing.assert_allclose(c3po.ewga(aucs, [2.0, 2.0]), aucs.mean(1))  # equal entropies: the plain mean
    np.testing.assert_allclose(c3po.ewga(aucs, np.asarray(h) + 1000.0), c3po.ewga(aucs, h))  # e^H's scale cancels
    assert c3po.ewga(aucs[0], h).shape == ()

    # 500 nats: e^500 is finite in float64 but e^510 is not (above ~709.8 overflows); a naive sum gives inf / inf
    big = np.array([500.0, 510.0, 300.0])
    row = np.array([0.1, 0.9, 0.5])
    with np.errstate(over="ignore", invalid="ignore"):
        assert not np.isfinite((np.exp(big * 2) * row).sum() / np.exp(big * 2).sum())
    value = float(c3po.ewga(row, big))
    expected = (0.1 * math.exp(-10.0) + 0.9) / (1.0 + math.exp(-10.0))  # e^-210 of the third is nothing
    assert math.isfinite(value) and value == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(c3po.ewga(row, big * 2), 0.9, atol=1e-12)  # dominated by the largest
    weights = evaluate.entropy_weights(big)
    assert weights.sum() == pytest.approx(1.0) and weights.argmax() == 1
    with pytest.raises(ValueError, match="finite"):
        c3po.ewga(row, [1.0, math.nan, 2.0])
    with pytest.raises(ValueError, match="one column per entropy"):
        c3po.ewga(aucs, [1.0, 2.0, 3.0])


def test_eps_grid_bounds() -> None:
    maze = c3po.eps_grid("maze")
    assert maze[0] == pytest.approx(1e-2) and maze[-1] == pytest.approx(1e3) and len(maze) == 33
    ratios = maze[1:] / maze[:-1]
    np.testing.assert_allclose(ratios, ratios[0])  # log-spaced
    hopper = c3po.eps_grid("hopper", num=5)  # bodies: squared metres
    np.testing.assert_allclose(hopper, [1e-3, 1e-2, 1e-1, 1.0, 10.0])
    assert evaluate.default_eps_range("humanoid") == envs.spec("humanoid").eps_range == (1e-3, 1e1)
    np.testing.assert_allclose(c3po.eps_grid("maze", eps_min=0.5, eps_max=8.0, num=5), [0.5, 1, 2, 4, 8])
    for kwargs in ({"eps_min": 10.0, "eps_max": 1.0}, {"eps_min": 0.0}, {"eps_max": math.inf}, {"num": 1}):
        with pytest.raises(ValueError, match="eps grid"):
            c3po.eps_grid("maze", **kwargs)
    # every option of the evaluation is documented (the docstring under each field)
    assert {f.name for f in dataclasses.fields(c3po.EvalConfig)} <= set(field_docs(c3po.EvalConfig))


# -- policies that do and do not reach -----------------------------------------------------------------


class Replay:
    """The oracle: replays, for goal i, the action sequence that produced goal i. The evaluator calls it once
    per step with every goal's env at once, row i pursuing goal i; each seed's episode is T calls, so the
    step is the call count modulo T."""

    def __init__(self, actions: np.ndarray):
        self.actions = torch.as_tensor(actions)  # (T, G, action_dim)
        self.calls = 0

    def __call__(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        assert obs.shape == goal.shape == (self.actions.shape[1], 2)
        action = self.actions[self.calls % len(self.actions)]
        self.calls += 1
        return action


def test_a_policy_replaying_each_goals_action_sequence_reaches_every_goal() -> None:
    env = envs.make("maze", **COMPACT_LAYOUT)  # start_noise 0: every episode starts at the start point
    steps, num = 20, 16
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (steps, num, 2)).astype(np.float32)
    final, _ = jax.jit(lambda a: rollout(env, env.reset(jax.random.key(0), num), a))(jnp.asarray(actions))
    goals = np.asarray(final.obs)
    assert np.sqrt(((goals - START) ** 2).sum(1)).max() > 3.0  # the walks went somewhere
    oracle = Replay(actions)
    eps = c3po.eps_grid("maze")
    result = c3po.evaluate_policy(oracle, env, goals, steps, seeds=[0, 1], eps=eps)
    assert oracle.calls == 2 * steps and result["seeds"] == [0, 1]
    assert result["min_distance"].shape == (2, num) and result["min_distance"].max() < 1e-6
    np.testing.assert_array_equal(result["curve"], 1.0)  # success at every eps of the grid, both seeds
    assert result["auc_mean"] == pytest.approx(1.0) and result["auc_std"] == 0.0
    # one step late is no longer exact: the oracle's success is its actions', not the evaluator's leniency
    late = Replay(np.concatenate([np.zeros_like(actions[:1]), actions[:-1]]))
    assert c3po.evaluate_policy(late, env, goals, steps, [0], eps)["min_distance"].max() > 1e-4


def test_still_and_random_policies_do_not_reach_far_goals() -> None:
    env = envs.make("maze", **COMPACT_LAYOUT)
    rng = np.random.default_rng(1)
    # goals in the second room (x in [-20, 10]) at least 25 from the start, beyond a wall: 20 steps of at
    # most sqrt(2) cannot get there
    far = np.stack([rng.uniform(-18.0, 8.0, 24), rng.uniform(-28.0, -2.0, 24)], 1).astype(np.float32)
    assert np.sqrt(((far - START) ** 2).sum(1)).min() >= 25.0
    eps = c3po.eps_grid("maze")
    evaluator = c3po.make_evaluator(env, torch.as_tensor(far), 20, jax.random.key(0))
    still = c3po.evaluate_policy(lambda obs, goal: torch.zeros_like(obs), env, far, 20, [0], eps,
                                 evaluator=evaluator)
    np.testing.assert_allclose(still["min_distance"][0], ((far - START) ** 2).sum(1), rtol=1e-5)  # never moved
    generator = torch.Generator().manual_seed(0)
    random = c3po.evaluate_policy(lambda obs, goal: 2 * torch.rand(obs.shape, generator=generator) - 1, env, far,
                                  20, [0, 1], eps, evaluator=evaluator)
    for result in (still, random):
        assert (result["curve"][:, eps <= 100.0] == 0).all()  # nothing within 10 units
        assert result["auc_mean"] < 0.05
    with pytest.raises(ValueError, match="runs 24 goals for 20 steps"):
        c3po.evaluate_policy(lambda o, g: torch.zeros_like(o), env, far[:5], 20, [0], eps, evaluator=evaluator)


# -- cross-validation of trained policies --------------------------------------------------------------

TINY = c3po_config(total_env_steps=320, num_envs=8, episode_length=20, batch_size=32, gamma=0.9, lr=1e-3,
                  hidden=(32, 32), init_alpha=0.1, learning_starts=64, buffer_size=400, updates_per_step=1.0,
                  initial_eps=50.0, success_window=16, num_train_goals=48, num_eval_goals=16, eval_every=0,
                  log_every=160, checkpoint_every=0, reward_scale=0.01, tensorboard=False)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Two tiny maze policies trained (a few seconds each) on two goal files: goals near the start (near)
    and spread over the start room (wide)."""
    root = tmp_path_factory.mktemp("evaluate")
    files = {"near": _goal_file(str(root / "near.npz"), _disc(80, 5.0, seed=0)),
             "wide": _goal_file(str(root / "wide.npz"), _disc(80, 13.0, seed=1))}
    out = {}
    torch.set_num_threads(1)
    for name, file in files.items():
        Trainer("maze", file, str(root / f"run_{name}"), TINY).run(progress=False)
        out[name], out[f"{name}_goals"] = str(root / f"run_{name}"), file
    out["root"] = str(root)
    return out


def test_cross_validation_of_two_trained_policies_writes_the_report(trained, tmp_path) -> None:
    config = c3po.EvalConfig(episode_length=TINY.episode_length, seeds=(0, 1), num_eps=17,
                             num_train_goals=TINY.num_train_goals, num_eval_goals=TINY.num_eval_goals,
                             split_seed=TINY.sac.seed, entropy=FAST_ENTROPY)
    policies = {"near": trained["near"], "wide": trained["wide"],
                "still": lambda obs, goal: torch.zeros_like(obs)}
    eval_sets = {"near": trained["near_goals"], "wide": dataset.load_goals(trained["wide_goals"])}
    inputs = crossval.prepare_inputs("maze", policies, eval_sets, config)
    # the evaluation split of each file is the one its training run held out
    trainer = Trainer("maze", trained["near_goals"], str(tmp_path / "again"), TINY)
    torch.testing.assert_close(inputs.eval_goals["near"], trainer.eval_goals)
    assert inputs.env_overrides["start"] == COMPACT_LAYOUT["start"]
    assert inputs.entropy_states["near"].shape == (TINY.num_eval_goals, 2)
    whole = crossval.prepare_inputs("maze", policies, eval_sets, dataclasses.replace(config, entropy_of="file"))
    assert whole.entropy_states["near"].shape == (80, 2) and whole.eval_goals["near"].shape == (16, 2)

    results = c3po.cross_validate(policies, eval_sets, "maze", config)
    assert results["policies"] == ["near", "wide", "still"] and results["eval_sets"] == ["near", "wide"]
    assert results["auc"].shape == results["auc_std"].shape == (3, 2)
    assert results["auc_per_seed"].shape == (3, 2, 2) and results["curve_mean"].shape == (3, 2, 17)
    assert np.isfinite(results["auc"]).all() and (results["auc"] >= 0).all() and (results["auc"] <= 1).all()
    assert results["min_distance"]["wide"]["near"].shape == (2, TINY.num_eval_goals)
    assert all(math.isfinite(h) for h in results["entropy"].values())
    h = np.array([results["entropy"][s] for s in results["eval_sets"]])
    w = np.exp(h - h.max())  # EWGA's closed form: AUCs weighted by exp(entropy), normalised
    np.testing.assert_allclose(results["ewga"], results["auc"] @ (w / w.sum()), rtol=1e-12)
    # the still policy's distances are those of the start point: its row is a closed form
    still = ((inputs.eval_goals["wide"].numpy() - START) ** 2).sum(1)
    np.testing.assert_allclose(results["min_distance"]["still"]["wide"][0], still, rtol=1e-5)
    log_eps = np.log(results["eps"])  # the AUC's closed form: the success curve's mean over log(eps), trapezoids
    curve = (still[None, :] < results["eps"][:, None]).mean(1)
    area = np.sum(0.5 * (curve[1:] + curve[:-1]) * np.diff(log_eps)) / (log_eps[-1] - log_eps[0])
    assert results["auc"][2, 1] == pytest.approx(area)

    out = str(tmp_path / "report")
    c3po.write_report(out, results)
    assert sorted(os.listdir(out)) == sorted(report.REPORT_FILES)  # no temporary files left behind
    for png in ("success_curves.png", "ewga.png"):
        assert_drawn(os.path.join(out, png))
    table = open(os.path.join(out, "table.md")).read()
    assert "| policy \\ evaluation set | near | wide | EWGA |" in table
    assert sum(line.startswith(("| near |", "| wide |", "| still |")) for line in table.splitlines()) == 3
    saved = json.load(open(os.path.join(out, "results.json")))
    np.testing.assert_allclose(saved["auc"], results["auc"])
    assert saved["seeds"] == [0, 1] and saved["config"]["entropy"]["epochs"] == 5


def test_cli_evaluates_a_compare_folder_with_the_training_settings(trained, tmp_path, capsys) -> None:
    """``--eval-goals`` takes `chronogem compare`'s layout, OUT/goals/METHOD_seedS.npz, as it is."""
    compare = tmp_path / "compare"
    os.makedirs(compare / "goals")
    for method, run in (("chronogem", "wide"), ("random", "near")):
        with open(trained[f"{run}_goals"], "rb") as src, open(compare / "goals" / f"{method}_seed0.npz", "wb") as dst:
            dst.write(src.read())
    assert list(crossval.compare_eval_sets(str(compare))) == ["chronogem_seed0", "random_seed0"]
    out = str(tmp_path / "cli")
    code = main(["evaluate", "--env", "maze", "--policies", f"near={trained['near']},wide={trained['wide']}",
                 "--eval-goals", str(compare), "--out", out, "--seeds", "1", "--num-eps", "9",
                 "--entropies", "chronogem_seed0=5.0,random_seed0=3.0"])
    assert code == 0, capsys.readouterr().err
    saved = json.load(open(os.path.join(out, "results.json")))
    # episode length and split come from the runs' config.json
    assert saved["episode_length"] == TINY.episode_length
    assert saved["num_goals"] == {"chronogem_seed0": 16, "random_seed0": 16}
    assert len(saved["eps"]) == 9 and saved["seeds"] == [0] and saved["entropy"]["random_seed0"] == 3.0
    assert np.asarray(saved["auc"]).shape == (2, 2)
    # policies given as run folders: their training curves come too
    assert sorted(os.listdir(out)) == sorted(report.REPORT_FILES + ("training_curves.png", "run.json"))  # run.json: the manifest
    with open(os.path.join(out, "training_curves.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_training_metrics_are_read_back_and_bad_files_are_clear_errors(trained, tmp_path) -> None:
    m = report.read_training_metrics(trained["near"])
    assert m["env_steps"][-1] == TINY.total_env_steps and np.all(np.diff(m["env_steps"]) > 0)
    assert np.all((m["success_rate_running"] >= 0) & (m["success_rate_running"] <= 1))
    assert np.all(m["eps"] <= TINY.initial_eps)
    with pytest.raises(FileNotFoundError, match="no C3PO training metrics"):
        report.read_training_metrics(str(tmp_path))
    (tmp_path / "metrics.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a C3PO metrics file"):
        report.read_training_metrics(str(tmp_path))


def test_cli_errors_come_before_anything_is_built(trained, tmp_path, monkeypatch, capsys) -> None:
    root = str(tmp_path)
    hopper_goals = _goal_file(os.path.join(root, "hopper.npz"),
                              np.random.default_rng(0).normal(size=(80, 12)).astype(np.float32), env="hopper",
                              overrides=None)
    default_layout = _goal_file(os.path.join(root, "default.npz"), _disc(80, 5.0, seed=2), overrides=None)
    small = _goal_file(os.path.join(root, "small.npz"), _disc(20, 5.0, seed=3))
    hopper_policy = os.path.join(root, "hopper_run")
    os.makedirs(hopper_policy)
    saved = torch.load(os.path.join(trained["near"], "policy.pt"), weights_only=True)
    hopper_meta = json.dumps({**json.loads(saved["meta"]), "env": "hopper"})
    torch.save({**saved, "meta": hopper_meta}, os.path.join(hopper_policy, "policy.pt"))

    def no_build(*args, **kwargs):
        raise AssertionError("an env was built or compiled before the inputs were checked")

    monkeypatch.setattr(envs, "make", no_build)
    monkeypatch.setattr(evaluate, "make_evaluator", no_build)
    good_policy, good_goals = f"a={trained['near']}", f"g={trained['near_goals']}"
    cases = [
        (good_policy, f"h={hopper_goals}", [], "is for env 'hopper', not 'maze'"),
        (f"a={os.path.join(root, 'missing_run')}", good_goals, [], "no C3PO policy at"),
        (f"a={hopper_policy}", good_goals, [], "was trained on env 'hopper', not 'maze'"),
        (good_policy, f"g={os.path.join(root, 'missing.npz')}", [], "does not exist"),
        (good_policy, f"d={default_layout}", [], "env overrides differ"),
        (good_policy, f"s={small}", [], "cannot split 20 distinct goals"),
        (good_policy, good_goals, ["--entropies", "x=1.0"], "unknown ['x'], missing ['g']"),
        (good_policy, good_goals, ["--entropies", "g=big"], "expected NAME=NATS"),
        (good_policy, good_goals, ["--eps-min", "5", "--eps-max", "1"], "eps grid"),
        (f"a={trained['near']},a={trained['wide']}", good_goals, [], "a repeated name 'a'"),
    ]
    for policies, goals, extra, message in cases:
        out = os.path.join(root, "out")
        code = main(["evaluate", "--env", "maze", "--policies", policies, "--eval-goals", goals, "--out", out,
                     *extra])
        err = capsys.readouterr().err
        assert code == 2 and message in err, (message, err)
        assert not os.path.exists(out)
    assert main(["evaluate", "--env", "pong", "--policies", good_policy, "--eval-goals", good_goals,
                 "--out", os.path.join(root, "out")]) == 2
    assert "unknown env 'pong'" in capsys.readouterr().err
    # the library checks the same before building anything
    with pytest.raises(ValueError, match="is for env 'hopper'"):
        c3po.cross_validate({"a": trained["near"]}, {"h": hopper_goals}, "maze")
    with pytest.raises(ValueError, match="differ"):
        c3po.cross_validate({"a": trained["near"]}, {"d": default_layout}, "maze",
                            dataclasses.replace(c3po.EvalConfig(), num_train_goals=48, num_eval_goals=16))
