"""`c3po expert` (c3po.expert_run): an expert trained into a folder and shown to do its task.

Contracts: the command writes its files and refuses bad input before any work; the test of motion
(``moves``) rejects the stand-still and the falling demonstrations; every expert committed under
benchmarks/results/ moves when its demonstration is rolled out afresh here, and the stand-still expert that
the imitation study first used does not.
"""

from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest

from c3po import expert_run as er
from c3po.cli import main
from c3po.expert import load_expert
from chronogem import envs

RESULTS = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "results")
STAND_STILL = os.path.join(RESULTS, "imitate_hopper_cpu", "expert")
COMMITTED = sorted(glob.glob(os.path.join(RESULTS, "experts_*", "*", er.SUMMARY_FILE)))


def _row(advance: float, healthy: int, steps: int = 300) -> dict[str, float]:
    return {"x_advance": advance, "healthy_steps": healthy, "steps": steps}


def test_moves_needs_health_and_advance() -> None:
    assert er.moves(_row(er.MIN_ADVANCE, 300)) and er.moves(_row(58.0, 298))  # a stumble of two steps
    assert not er.moves(_row(0.001, 300))  # stands still
    assert not er.moves(_row(5.0, 40))  # falls forward: far, but unhealthy from step 40 on
    assert not er.moves(_row(5.0, 280))  # 20 unhealthy steps of 300: more than 1 - MIN_HEALTHY_SHARE
    assert er.moves(_row(0.5, 300), min_advance=0.4) and not er.moves(_row(0.5, 300))


def test_expert_command_writes_its_folder(tmp_path: os.PathLike) -> None:
    out = tmp_path / "expert"
    argv = (f"expert --env hopper --out {out} --steps 96 --num-envs 4 --episode-length 20 --learning-starts 32 "
            "--batch-size 16 --hidden 16 --log-every 32 --demo-steps 12 --demo-seeds 2 --no-progress").split()
    assert main(argv) == 0
    summary = json.loads((out / er.SUMMARY_FILE).read_text())
    assert summary["env"] == "hopper" and summary["env_steps"] == 96 and summary["demo_steps"] == 12
    assert len(summary["per_seed"]) == 2 and summary["moves"] is False  # 96 steps of SAC teach no gait
    history = (out / er.HISTORY_FILE).read_text().splitlines()
    assert history[0].startswith("env_steps,") and len(history) == 1 + 3  # a row per log: 32, 64, 96
    for s in range(2):
        demo = np.load(out / f"demonstration_seed{s}.npz")
        assert demo["qpos"].shape == (13, 6) and demo["actions"].shape == (12, 3)
        assert summary["per_seed"][s]["return"] == pytest.approx(float(demo["rewards"].sum()), rel=1e-5)
    assert (out / "expert.png").stat().st_size > 0 and load_expert(str(out)).meta["total_env_steps"] == 96
    assert main(argv) == 2  # the folder holds an expert: --overwrite or another folder


@pytest.mark.parametrize("extra, message", [("--env maze", "no forward reward"), ("--max-seconds 0", "max-seconds"),
                                            ("--log-every 0", "log-every"), ("--demo-seeds 0", "seeds")])
def test_expert_command_refuses_bad_input(tmp_path: os.PathLike, capsys: pytest.CaptureFixture, extra: str,
                                          message: str) -> None:
    argv = f"expert --env hopper --out {tmp_path / 'e'} --steps 8 {extra}".split()
    assert main(argv) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "e").exists()


def _demo_row(folder: str) -> dict[str, float]:
    """An expert's seed-0 demonstration rolled out here (MuJoCo C on this CPU), summarised."""
    expert = load_expert(folder)
    env = envs.make(expert.meta["env"], **(expert.meta.get("env_overrides") or {}))
    return er.demonstration_summary(env, er.demonstrations(expert, env, er.DemoConfig(seeds=1))[0])


def test_the_stand_still_expert_does_not_move() -> None:
    row = _demo_row(STAND_STILL)
    assert row["healthy_steps"] == row["steps"] == 300 and abs(row["x_advance"]) < 0.01
    assert not er.moves(row)


@pytest.mark.parametrize("summary", COMMITTED, ids=[os.path.basename(os.path.dirname(p)) for p in COMMITTED])
def test_committed_experts_move_as_recorded(summary: str) -> None:
    recorded = json.loads(open(summary).read())
    row = _demo_row(os.path.dirname(summary))
    # Rolled out on another engine (MJX on the GPU that trained it, MuJoCo C here), the demonstration agrees
    # with the recorded one while the two stay close; an expert marked as moving moves here too.
    assert row["return"] == pytest.approx(recorded["per_seed"][0]["return"], rel=0.2)
    assert er.moves(row) == recorded["moves"]


def test_hopper_and_walker2d_have_a_committed_expert_that_moves() -> None:
    moving = {json.loads(open(p).read())["env"] for p in COMMITTED if json.loads(open(p).read())["moves"]}
    assert {"hopper", "walker2d"} <= moving


def test_imitate_demonstrates_in_the_experts_own_env(tmp_path: os.PathLike) -> None:
    from c3po.pursuit import expert_trajectory
    from c3po_files import write_policy

    hopper = envs.make("hopper")
    write_policy(tmp_path / "policy", hopper)
    strong = os.path.join(RESULTS, "experts_gpu_h100_2026-12-24", "hopper")  # action_scale=1.0, the policy's 0.1
    out = tmp_path / "out"
    argv = (f"imitate --env hopper --policy {tmp_path / 'policy'} --expert {strong} --every 5 --seeds 1 --steps 20 "
            f"--no-video --out {out}").split()
    assert main(argv) == 0
    report = json.loads((out / "imitation.json").read_text())
    assert report["expert_env_overrides"] == {"action_scale": 1.0}
    demo = expert_trajectory(load_expert(strong), envs.make("hopper", action_scale=1.0), 20, seed=0)
    assert report["rows"][0]["expert_return"] == pytest.approx(demo.ret, rel=1e-5)
    weak = expert_trajectory(load_expert(strong), hopper, 20, seed=0)  # the same expert at a tenth of its strength
    assert abs(weak.ret - demo.ret) > 1.0


def test_imitate_refuses_an_expert_of_another_env_configuration(tmp_path: os.PathLike,
                                                                capsys: pytest.CaptureFixture) -> None:
    from c3po.expert import save_expert
    from c3po_files import write_policy

    write_policy(tmp_path / "policy", envs.make("hopper"))
    expert = load_expert(os.path.join(RESULTS, "experts_gpu_h100_2026-12-24", "hopper"))
    expert.meta = {**expert.meta, "env_overrides": {"action_scale": 1.0, "action_repeat": 3}}
    save_expert(str(tmp_path / "expert"), expert)
    argv = f"imitate --env hopper --policy {tmp_path / 'policy'} --expert {tmp_path / 'expert'} --out {tmp_path / 'o'}"
    assert main(argv.split()) == 2
    assert "only action_scale may differ" in capsys.readouterr().err and not (tmp_path / "o").exists()
