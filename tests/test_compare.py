"""`chronogem compare`: every method gets the same budget, the report is written, and a finished method or
seed is never recomputed."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from chronogem import compare, compare_report, envs
from chronogem.compare import CompareConfig, run_compare
from chronogem.dataset import distinct_rows, load_goals
from chronogem.envs.maze import COMPACT_LAYOUT
from chronogem.explorer import ExplorerConfig
from chronogem.metrics import EntropyConfig

TINY_EXPLORER = ExplorerConfig(num_states=128, branching=4, horizon=20, density_hparams=(("hidden_features", 16),
                               ("num_layers", 2), ("backend", "zuko")), lr=1e-3, batch_size=256,
                               min_ess_fraction=None, max_log_weight_ratio=3.0)
TINY_ENTROPY = EntropyConfig(epochs=3, hparams=(("hidden_features", 16), ("num_layers", 2), ("backend", "zuko")))


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("compare"))
    cfg = CompareConfig(env="maze", methods=("chronogem", "random"), seeds=2, entropy=TINY_ENTROPY)
    summary = run_compare(cfg, out, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)
    return out, cfg, summary


def test_every_method_spends_the_same_budget(compared) -> None:
    out, cfg, summary = compared
    budget = 128 * 4 * 20
    assert summary["interactions_per_method"] == budget
    for method in cfg.methods:
        for seed in range(cfg.seeds):
            goals = load_goals(compare.dataset_path(out, method, seed), env="maze")
            assert goals.meta["interactions"] == budget
            assert goals.meta["method"] in (method, "random_walk")
    # the random walk spends the budget on episodes as long as ChronoGEM's horizon: N = budget // T walkers
    assert len(load_goals(compare.dataset_path(out, "random", 0))) == budget // 20


def test_report_files_and_summary(compared) -> None:
    out, cfg, summary = compared
    for name in ("table.md", "summary.json", "entropy_box.png", "heatmaps.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    table = open(os.path.join(out, "table.md")).read()
    assert "chronogem" in table and "random" in table and "share in top_left" in table
    assert set(summary["ordering_by_entropy"]) == {"chronogem", "random"}
    assert summary["entropy_dims"] == [2] and "over the 2 coordinates that vary" in table
    for method, row in summary["methods"].items():
        mean, std = row["entropy"]
        assert mean == mean and std >= 0  # finite mean, a spread over the two seeds
        shares = [v[0] for v in row["room_shares"].values()]
        assert sum(shares) == pytest.approx(1.0, abs=1e-6)
    seeds = [json.load(open(compare.metrics_path(out, "random", s)))["seed"] for s in range(2)]
    assert seeds == [0, 1]
    verdict = summary["paper_ordering"]  # the table states it in words
    assert verdict["ordering"] == summary["ordering_by_entropy"] and "The paper's ordering, by the bound: " in table
    # the second estimator and whether the two agree
    assert set(summary["ordering_by_knn_entropy"]) == {"chronogem", "random"}
    assert summary["estimators_agree_on_ordering"] == (summary["ordering_by_knn_entropy"] == summary["ordering_by_entropy"])
    assert "k-NN entropy" in table and summary["coordinates"] == ["intrinsic"]


def test_paper_ordering_by_means_and_by_seeds() -> None:
    clear = compare_report.paper_ordering({"chronogem": [5.0, 6.0], "rnd": [3.0, 4.0], "random": [1.0, 2.0]})
    assert clear["ordering"] == ["chronogem", "rnd", "random"]
    assert clear["best_highest"] and clear["best_separated"] and clear["worst_lowest"] and clear["worst_separated"]
    assert clear["gap_nats"] == pytest.approx(2.0)
    # first on the mean, but one seed below another method's seed: not separated
    overlap = compare_report.paper_ordering({"chronogem": [2.5, 9.5], "smm": [3.0, 4.0], "random": [3.5, 0.5]})
    assert overlap["best_highest"] and not overlap["best_separated"]
    assert overlap["worst_lowest"] and not overlap["worst_separated"]
    text = compare_report.ordering_text(overlap)
    assert "ChronoGEM highest on the mean only" in text and "random walk lowest on the mean only" in text
    # a random walk above ChronoGEM: neither holds, and the gap is negative
    flipped = compare_report.paper_ordering({"chronogem": [1.0], "random": [2.0]})
    assert not flipped["best_highest"] and not flipped["worst_lowest"] and flipped["gap_nats"] == pytest.approx(-1.0)
    assert "ChronoGEM is not highest" in compare_report.ordering_text(flipped)
    with pytest.raises(ValueError, match="random"):
        compare_report.paper_ordering({"chronogem": [1.0], "rnd": [0.5]})


def test_every_method_is_measured_on_the_same_number_of_states(compared) -> None:
    """The random walk holds budget // T = 512 distinct states, ChronoGEM N = 128 with copies left by
    resampling: every set is measured on the fewest distinct states any of them holds."""
    out, cfg, summary = compared
    walk = json.load(open(compare.metrics_path(out, "random", 0)))
    chrono = json.load(open(compare.metrics_path(out, "chronogem", 0)))
    fewest = min(json.load(open(compare.metrics_path(out, m, s)))["num_distinct"] for m in cfg.methods for s in range(2))
    assert (walk["num_states"], walk["num_distinct"], walk["measured_states"]) == (512, 512, fewest)
    assert chrono["num_states"] == 128 and chrono["num_distinct"] <= 128 and chrono["measured_states"] == fewest
    coords = np.load(compare.coords_path(out, "random", 0))  # re-measurable without the goal set
    assert coords.shape == (fewest, 2) and len(np.unique(coords, axis=0)) == fewest
    assert chrono["run_wall_s"] > 0 and chrono["run_device"].startswith("CPU")  # from the run's timing file
    std = np.array(walk["root_xy_std"])
    assert walk["root_spread"] == pytest.approx(float(np.sqrt((std ** 2).sum())))
    assert summary["measured_states"] == fewest
    assert f"measured on {fewest} of its distinct states" in open(f"{out}/table.md").read()
    # the room shares are over the measured states: multiples of 1/fewest
    shares = np.array(list(walk["room_shares"].values())) * fewest
    np.testing.assert_allclose(shares, shares.round(), atol=1e-6)


def test_measure_removes_copies_and_estimates_a_uniform_square() -> None:
    """A maze goal set of 3000 uniform points in a 40 x 40 square of the start room, every point twice: the
    copies are removed before either estimate, and the k-NN entropy comes within 0.1 nats of log(1600)."""
    from chronogem.dataset import GoalSet

    rng = np.random.default_rng(0)
    xy = rng.uniform([55.0, -40.0], [95.0, 0.0], size=(3000, 2)).astype(np.float32)
    both = np.concatenate([xy, xy])
    import torch

    goals = GoalSet(torch.as_tensor(both), {"pos": torch.as_tensor(both)}, {"env": "maze", "interactions": 0})
    record = compare.measure(goals, envs.make("maze"), "maze", CompareConfig(entropy=TINY_ENTROPY), 4000)
    assert (record["num_states"], record["num_distinct"], record["measured_states"]) == (6000, 3000, 3000)
    assert abs(record["entropy_knn"] - np.log(1600.0)) < 0.1
    assert record["entropy"] > record["entropy_knn"] - 0.5 and record["coords"].shape == (3000, 2)


def test_measure_subset_is_all_or_a_fixed_distinct_sample() -> None:
    np.testing.assert_array_equal(compare.measure_subset(5, 8), np.arange(5))
    pick = compare.measure_subset(1000, 100)
    assert len(pick) == len(np.unique(pick)) == 100 and pick.max() < 1000 and (np.diff(pick) > 0).all()
    np.testing.assert_array_equal(pick, compare.measure_subset(1000, 100))
    with pytest.raises(ValueError):
        compare.measure_subset(10, 0)


def test_measurement_device_defaults_to_the_gpu_and_a_bad_one_fails_before_any_run(tmp_path, monkeypatch) -> None:
    import torch

    assert compare.measure_device(CompareConfig()) == ("cuda" if torch.cuda.is_available() else "cpu")
    assert compare.measure_device(CompareConfig(measure_device="cpu")) == "cpu"

    def fail(*args, **kwargs):
        raise AssertionError("a method ran although the measurement device is unusable")

    monkeypatch.setattr(compare, "RUNNERS", {m: fail for m in compare.METHODS})
    cfg = CompareConfig(env="maze", methods=("random",), seeds=1, measure_device="no-such-device")
    with pytest.raises(ValueError, match="no-such-device"):
        run_compare(cfg, str(tmp_path), TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)


def test_view_extent_is_a_square_around_every_point_inside_the_grid() -> None:
    grid = (-40.0, 40.0, -40.0, 40.0)
    planar = [np.array([[-0.1, 0.0], [0.2, 0.0]]), np.array([[0.05, 0.0]])]  # y constant, as on hopper
    (x0, x1, y0, y1), cell = compare_report.view_extent(planar, grid)
    assert x1 - x0 == pytest.approx(y1 - y0) == pytest.approx(0.3 * 1.2)
    assert x0 < -0.1 and x1 > 0.2 and y0 < 0.0 < y1 and cell == pytest.approx((x1 - x0) / 80)
    # a set reaching past the grid's edge: the view is the grid, not beyond it
    (x0, x1, y0, y1), _ = compare_report.view_extent([np.array([[-39.0, 0.0], [45.0, 3.0]])], grid)
    assert (x0, x1, y0, y1) == pytest.approx(grid)
    # near an edge the square shifts inside
    (x0, x1, _, _), _ = compare_report.view_extent([np.array([[38.0, 0.0], [39.9, 1.0]])], grid)
    assert x1 == pytest.approx(40.0) and x0 < 38.0
    with pytest.raises(ValueError):
        compare_report.view_extent([np.full((3, 2), np.nan)], grid)


def test_entropy_panels_draw_one_png_and_refuse_nothing_to_draw(tmp_path) -> None:
    from chronogem import plots

    path = str(tmp_path / "bodies.png")
    plots.entropy_panels(path, {"hopper": {"chronogem": [-17.0, -18.0], "random": [-19.0]}, "ant": {"random": [1.0]}})
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n" and not os.path.exists(path + ".tmp.png")
    with pytest.raises(ValueError):
        plots.entropy_panels(path, {})


def test_entropy_panels_name_their_estimate(tmp_path, monkeypatch) -> None:
    from chronogem import plots

    labels = []
    monkeypatch.setattr(plots, "save_png", lambda path, fig: labels.append([ax.get_ylabel() for ax in fig.axes]))
    panels = {"hopper": {"chronogem": [-9.0], "random": [-13.0]}, "ant": {"random": [11.5]}}
    plots.entropy_panels(str(tmp_path / "b.png"), panels)
    plots.entropy_panels(str(tmp_path / "k.png"), panels, ylabel="k-NN entropy (nats)")
    assert labels == [["entropy upper bound (nats)"] * 2, ["k-NN entropy (nats)"] * 2]


def test_finished_runs_are_not_recomputed(compared, monkeypatch) -> None:
    out, cfg, _ = compared

    def fail(*args, **kwargs):
        raise AssertionError("a finished method/seed was recomputed")

    monkeypatch.setattr(compare, "RUNNERS", {m: fail for m in compare.METHODS})
    monkeypatch.setattr(compare, "measure", fail)
    before = os.path.getmtime(compare.dataset_path(out, "chronogem", 0))
    run_compare(cfg, out, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)
    assert os.path.getmtime(compare.dataset_path(out, "chronogem", 0)) == before


def test_metrics_without_goal_sets_resume_and_draw_from_the_stored_roots(compared, tmp_path, monkeypatch) -> None:
    """A GPU run may bring back only the metrics (goal sets are large): such runs are not rerun, and the
    heatmaps come from the roots stored beside the metrics, which are the measured subset's."""
    import shutil

    out, cfg, summary = compared
    for method in cfg.methods:
        xy = np.load(compare.roots_path(out, method, 0))
        goals = load_goals(compare.dataset_path(out, method, 0), env="maze")
        distinct = distinct_rows(goals.obs).numpy()  # the maze's coordinates are its observations
        pick = distinct[compare.measure_subset(len(distinct), summary["measured_states"])]
        assert xy.shape == (len(pick), 2)
        np.testing.assert_allclose(xy, goals.physics["pos"].numpy().astype(np.float64)[pick], atol=1e-6)
    copy = str(tmp_path / "metrics_only")
    shutil.copytree(out, copy)
    shutil.rmtree(os.path.join(copy, "goals"))
    os.remove(compare.roots_path(copy, "random", 0))  # measured before roots were stored: seed 1 is drawn

    def fail(*args, **kwargs):
        raise AssertionError("a measured run was rerun")

    monkeypatch.setattr(compare, "RUNNERS", {m: fail for m in compare.METHODS})
    monkeypatch.setattr(compare, "measure", fail)
    os.remove(os.path.join(copy, "heatmaps.png"))
    again = run_compare(cfg, copy, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)
    assert again["methods"] == summary["methods"]
    assert os.path.getsize(os.path.join(copy, "heatmaps.png")) > 0
    env = envs.make("maze", **COMPACT_LAYOUT)
    found = compare.heatmap_roots(copy, cfg, env, summary["measured_states"])
    assert [(m, s) for m, s, _ in found] == [("chronogem", 0), ("random", 1)]


def test_bad_methods_are_a_clear_error(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"CompareConfig.methods = \('chronogem', 'ppo'\): must be a non-empty "
                       "tuple of methods among chronogem, random, rnd, smm"):
        run_compare(CompareConfig(methods=("chronogem", "ppo")), str(tmp_path), TINY_EXPLORER)
    with pytest.raises(ValueError, match="measure_states"):
        run_compare(CompareConfig(measure_states=0), str(tmp_path), TINY_EXPLORER)
    assert not os.listdir(tmp_path)  # nothing ran


def test_cli_rejects_unknown_env_and_method(capsys) -> None:
    from chronogem.cli import main

    assert main(["compare", "--env", "pendulum"]) == 2
    assert "valid names" in capsys.readouterr().err
    assert main(["compare", "--methods", "chronogem,ppo"]) == 2
    assert "valid: chronogem" in capsys.readouterr().err


def test_seed_zero_of_every_method_runs_first(tmp_path, monkeypatch) -> None:
    """A comparison cut short still holds one seed of each method: seeds are the outer loop."""
    calls = []

    class Stop(Exception):
        pass

    def record(path, env_name, env, seed, *args, **kwargs):
        calls.append((os.path.basename(path), seed))
        if len(calls) == 3:
            raise Stop

    monkeypatch.setattr(compare, "RUNNERS", {m: record for m in compare.METHODS})
    monkeypatch.setattr(compare, "measure", lambda *args: {})  # nothing was written to measure
    monkeypatch.setattr(compare, "load_goals", lambda *args, **kwargs: None)
    cfg = CompareConfig(env="maze", methods=("chronogem", "random", "rnd"), seeds=2, entropy=TINY_ENTROPY)
    with pytest.raises(Stop):
        run_compare(cfg, str(tmp_path), TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False,
                    log=lambda s: None)
    assert calls == [("chronogem_seed0.npz", 0), ("random_seed0.npz", 0), ("rnd_seed0.npz", 0)]


def test_learner_update_mode_reaches_the_baselines_sac(tmp_path) -> None:
    for kind in ("rnd", "smm"):
        cfg = compare.learned_config(kind, TINY_EXPLORER, seed=3, update_mode="compile")
        assert (cfg.sac.update_mode, cfg.seed, cfg.episode_length, cfg.num_states) == ("compile", 3, 20, 128)
        assert compare.learned_config(kind, TINY_EXPLORER, seed=0).sac.update_mode == "auto"
    with pytest.raises(ValueError, match="update_mode"):
        run_compare(CompareConfig(learner_update_mode="fast"), str(tmp_path), TINY_EXPLORER)
    assert not os.listdir(tmp_path)  # nothing ran


def test_run_devices_name_a_mixed_comparison() -> None:
    """A comparison resumed on another machine says which device ran how many runs."""
    one = {"a": [{"run_device": "H100"}, {"run_device": "H100"}]}
    assert compare_report.run_devices(one) == {"H100": 2} and compare_report.devices_text(compare_report.run_devices(one)) == "H100"
    mixed = {"a": [{"run_device": "H200"}, {"run_device": "H100"}], "b": [{"run_device": "H100"}, {}]}
    counts = compare_report.run_devices(mixed)
    assert counts == {"H200": 1, "H100": 2, "unrecorded": 1}
    assert compare_report.devices_text(counts) == "H100: 2 runs; H200: 1 run; unrecorded: 1 run"


class _Stop(Exception):
    pass


def _stop_at_first_run(*args, **kwargs):
    raise _Stop


def test_a_folder_made_with_other_settings_is_refused_field_by_field(compared, tmp_path, monkeypatch) -> None:
    """Cached runs are reused only with the settings that made them: another horizon is refused with every
    field that differs named (the horizon, and with it every method's budget), before anything runs; a folder
    holding runs but no record of their settings is refused too; --overwrite starts again."""
    import dataclasses
    import shutil

    out, cfg, _ = compared
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy)
    monkeypatch.setattr(compare, "RUNNERS", {m: _stop_at_first_run for m in compare.METHODS})
    longer = dataclasses.replace(TINY_EXPLORER, horizon=21)
    with pytest.raises(ValueError, match=r"other settings \(explorer\.horizon: 20 -> 21; interactions: 10240 -> "
                                         r"10752\); pass --overwrite"):
        run_compare(cfg, copy, longer, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)
    with pytest.raises(ValueError, match=r"knn_k: 3 -> 5"):
        run_compare(dataclasses.replace(cfg, knn_k=5), copy, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT,
                    progress=False, log=lambda s: None)
    with pytest.raises(ValueError, match=r"env_overrides\.start: \[35\.0, -15\.0\] -> \[30\.0, -15\.0\]"):
        run_compare(cfg, copy, TINY_EXPLORER, env_overrides={**COMPACT_LAYOUT, "start": (30.0, -15.0)},
                    progress=False, log=lambda s: None)
    assert sorted(os.listdir(copy)) == sorted(os.listdir(out))  # nothing was touched

    os.remove(os.path.join(copy, compare.SETTINGS))
    with pytest.raises(ValueError, match="without a record of the settings"):
        run_compare(cfg, copy, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None)

    with pytest.raises(_Stop):  # --overwrite: the old runs go, the new settings are recorded, the runs start
        run_compare(cfg, copy, longer, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None,
                    overwrite=True)
    assert sorted(os.listdir(copy)) == ["goals", compare.SETTINGS] and os.listdir(os.path.join(copy, "goals")) == []
    with open(os.path.join(copy, compare.SETTINGS)) as f:
        assert json.load(f)["explorer"]["horizon"] == 21


def test_cli_compare_refuses_a_folder_made_with_another_horizon(compared, tmp_path, capsys) -> None:
    """The command line: one error line naming the field, exit status 2."""
    import shutil

    from chronogem.cli import main

    out, _, _ = compared
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy)
    assert main(["compare", "--env", "maze", "--methods", "chronogem,random", "--seeds", "2", "--num-states", "128",
                 "--horizon", "21", "--out", copy, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "explorer.horizon: 20 -> 21" in err and err.count("\n") == 1


def _copied_chronogem(source: str, keep_every: int):
    """A ChronoGEM runner that writes the source comparison's goal set for that seed with each
    ``keep_every``-th state repeated in place of its neighbours: as many states, fewer distinct."""
    import torch

    from chronogem.dataset import save_goals

    def run(path, env_name, env, seed, *args, **kwargs):
        goals = load_goals(compare.dataset_path(source, "chronogem", seed), env="maze")
        sub = goals.subset((torch.arange(len(goals)) // keep_every) * keep_every)
        save_goals(path, env="maze", obs=sub.obs, physics=sub.physics, method="chronogem", config={}, seed=seed,
                   interactions=goals.meta["interactions"], env_overrides=COMPACT_LAYOUT)

    return run


def test_baselines_are_taken_from_another_comparison_and_measured_again_from_their_stored_states(
        compared, tmp_path, monkeypatch) -> None:
    """A comparison that changes ChronoGEM alone (here its weight cap) takes over the baselines' runs of
    another instead of running them: the copies name their source, in the records and the table. Their goal
    sets gone, they are measured again on the new ChronoGEM's fewer distinct states from the coordinates and
    roots stored beside their metrics: a fixed random subset of those, whose k-NN entropy is the one the
    stored coordinates give directly."""
    import dataclasses
    import shutil

    import torch

    from chronogem import metrics

    out, cfg, summary = compared
    source = str(tmp_path / "source")
    shutil.copytree(out, source)
    for seed in range(cfg.seeds):
        os.remove(compare.dataset_path(source, "random", seed))
    runners = {"chronogem": _copied_chronogem(out, keep_every=4), "random": _stop_at_first_run}
    monkeypatch.setattr(compare, "RUNNERS", runners)
    new = str(tmp_path / "capped_harder")
    rule = dataclasses.replace(TINY_EXPLORER, max_log_weight_ratio=2.0)
    logged = []
    again = run_compare(cfg, new, rule, env_overrides=COMPACT_LAYOUT, progress=False, log=logged.append,
                        baselines_from=source)
    fewest = again["measured_states"]
    assert fewest <= 128 // 4 < summary["measured_states"]
    assert again["runs_taken_from"] == {"random_seed0": source, "random_seed1": source}
    assert f"Runs taken over from the comparison in {source}" in open(os.path.join(new, "table.md")).read()
    assert any("measured again" in line and "(stored)" in line for line in logged)
    for seed in range(cfg.seeds):
        walk = json.load(open(compare.metrics_path(new, "random", seed)))
        old = json.load(open(compare.metrics_path(out, "random", seed)))
        assert walk["measured_states"] == fewest and walk["copied_from"] == source
        assert walk["measured_from"] == "stored coordinates" and walk["num_distinct"] == old["num_distinct"]
        stored = np.load(compare.coords_path(out, "random", seed))
        coords = np.load(compare.coords_path(new, "random", seed))
        assert coords.shape == (fewest, 2)
        np.testing.assert_array_equal(coords, stored[compare.measure_subset(len(stored), fewest)])
        knn = metrics.knn_entropy(torch.as_tensor(coords), k=cfg.knn_k, device="cpu").entropy
        assert walk["entropy_knn"] == pytest.approx(knn)
    # the source's ChronoGEM runs, made with the other rule, are not taken
    assert json.load(open(compare.metrics_path(new, "chronogem", 0))).get("copied_from") is None
    # a run the folder holds already, measured or not, is its own
    os.remove(compare.metrics_path(new, "random", 1))
    np.savez(compare.dataset_path(new, "random", 1), mine=np.zeros(1))
    assert compare.import_baselines(new, source, cfg.methods, cfg.seeds, log=lambda s: None) == []
    assert "mine" in np.load(compare.dataset_path(new, "random", 1)).files


def test_baselines_from_a_comparison_with_other_baseline_settings_are_refused(compared, tmp_path, monkeypatch) -> None:
    """Another horizon changes what the baselines ran (their episode length and budget): refused, naming
    each field, before anything runs or is copied; a folder without a settings record is refused too."""
    import dataclasses

    out, cfg, _ = compared
    monkeypatch.setattr(compare, "RUNNERS", {m: _stop_at_first_run for m in compare.METHODS})
    new = str(tmp_path / "new")
    longer = dataclasses.replace(TINY_EXPLORER, horizon=21)
    with pytest.raises(ValueError, match=r"--baselines-from .*other settings \(explorer\.horizon: 20 -> 21; "
                                         r"interactions: 10240 -> 10752\)"):
        run_compare(cfg, new, longer, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None,
                    baselines_from=out)
    assert not os.path.exists(new)
    with pytest.raises(ValueError, match="not a comparison folder"):
        run_compare(cfg, new, TINY_EXPLORER, env_overrides=COMPACT_LAYOUT, progress=False, log=lambda s: None,
                    baselines_from=str(tmp_path))


def test_cli_compare_baselines_from_a_folder_without_settings_is_one_error_line(tmp_path, capsys) -> None:
    from chronogem.cli import main

    assert main(["compare", "--env", "maze", "--methods", "chronogem,random", "--seeds", "1", "--num-states", "128",
                 "--out", str(tmp_path / "new"), "--baselines-from", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --baselines-from ") and "not a comparison folder" in err and err.count("\n") == 1


def test_a_comparison_folder_ignores_how_the_work_was_split() -> None:
    """Settings that only split the work (score and step chunks) do not make another comparison; the rest do."""
    from chronogem.compare_runs import settings_changes

    saved = {"env": "humanoid", "explorer": {"num_states": 4, "score_chunk": 8}}
    assert settings_changes(saved, {"env": "humanoid", "explorer": {"num_states": 4, "step_chunk": 2}}) == []
    assert settings_changes(saved, {"env": "humanoid", "explorer": {"num_states": 8}}) == ["explorer.num_states: 4 -> 8"]
