"""Learning on the simulated robot (backend=robot): killed in the middle of its first iteration and
resumed, 2 iterations of block Task 1 finish in real time and no finished rollout runs twice;
the paper's stopping condition; the return move is certified."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from imogic_jax.executor.robot_rollouts import JOURNAL_DIR, return_policy
from imogic_jax.tasks import make_task
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.trainer import learned

# A real-time run (a 100 Hz loop against a simulated robot over loopback): `make test` runs these
# after the parallel part, alone, so that no other test takes the loop's core on a 2-core machine.
pytestmark = pytest.mark.realtime

REPO = Path(__file__).resolve().parents[2]
NUM_SAMPLES = 3
# A wider workspace margin than the default 0.05 m: iteration 2's first rollout comes within a
# millimetre of the default box (a fresh clone's CI run stopped it at s[0] = -0.6502 against
# -0.65), and the 100 Hz loop's timing decides whether it crosses. These tests are about the
# journal and resuming; the workspace stop has its own (test_session.py).
TRAIN = [sys.executable, "-m", "experiments.train", "backend=robot", "robot=sim", "task=block_task1",
         f"num_samples={NUM_SAMPLES}", "num_elites=1", "iterations=2", "video=false", "figures=false",
         "limits.workspace_margin=0.1"]


def journaled(run_dir: Path) -> dict[Path, float]:
    return {path: path.stat().st_mtime_ns for path in (run_dir / JOURNAL_DIR).glob("*/rollout_*.npz")}


def test_killed_mid_iteration_and_resumed_it_loses_no_finished_rollout(tmp_path):
    run_dir = tmp_path / "robot_run"
    first = subprocess.Popen([*TRAIN, f"hydra.run.dir={run_dir}"], cwd=REPO, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 240
    while len(journaled(run_dir)) < 2 and time.monotonic() < deadline and first.poll() is None:
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)  # mid-iteration: no checkpoint yet, 2 of 3 rollouts journaled
    first.wait(timeout=30)
    before = journaled(run_dir)
    assert len(before) == 2
    checkpoints = run_dir / "checkpoints"
    assert not checkpoints.exists() or not any(path.name.isdigit() for path in checkpoints.iterdir())

    resumed = subprocess.run([*TRAIN, f"hydra.run.dir={run_dir}", "resume=true"], cwd=REPO, capture_output=True,
                             text=True, timeout=400)
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert resumed.stdout.count("taken from the journal") == 2
    after = journaled(run_dir)
    assert all(after[path] == stamp for path, stamp in before.items())  # never run or written again
    assert len(after) == 2 * NUM_SAMPLES + 1  # both iterations, and the deployed policy's evaluation
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [record["iteration"] for record in records] == [1, 2]
    assert all(record["stability_violations"] == 0 and record["certificate_violations"] == 0 for record in records)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["deployed_policy"]["certificate"]["certified"]
    for path in after:  # every rollout kept its per-tick log
        assert path.with_suffix(".parquet").stat().st_size > 0


def _history(successes: list[int], returns: list[float]) -> list[list[dict]]:
    return [[{"success_rate": count / 15, "return_mean": value}] for count, value in zip(successes, returns,
                                                                                          strict=True)]


def test_the_paper_s_stopping_condition_needs_ten_successes_and_a_plateau():
    config = TrainConfig(task="peg_in_hole", task_options={}, K=2, beta=10.0, stop_successes=10)
    assert learned(config, _history([9, 10, 11, 11], [-100.0, -99.0, -98.0, -97.0]))
    assert not learned(config, _history([9, 10, 11, 9], [-100.0, -99.0, -98.0, -97.0]))  # 9 < 10 last
    assert not learned(config, _history([11, 11, 11, 11], [-200.0, -150.0, -120.0, -100.0]))  # still rising
    assert not learned(config, _history([11, 11], [-100.0, -100.0]))  # too few iterations to judge
    assert not learned(TrainConfig(task="peg_in_hole", task_options={}, K=2, beta=10.0),
                       _history([15] * 5, [-1.0] * 5))  # off by default
    with pytest.raises(ValueError, match="'stop_successes' = 16"):
        TrainConfig(task="peg_in_hole", task_options={}, K=2, beta=10.0, stop_successes=16)


@pytest.mark.parametrize("name", ["block_task1", "block_task2", "peg_in_hole"])
def test_the_return_move_is_a_certified_spring_damper_and_its_waypoints_avoid_the_walls(name):
    task = make_task(name)
    params = return_policy(task, task.timing.control_dt)  # raises if uncertified
    assert params.sharpness.shape == (0,)
    start = np.asarray(task.start_observation().s)
    goal = np.zeros(task.dim)
    for waypoint in (*task.return_waypoints(goal), start):
        if name.startswith("block"):
            task.validate_initial_qpos(waypoint + task.goal)  # the block there overlaps no wall
    if name == "peg_in_hole":
        up = task.return_waypoints(goal)
        assert len(up) == 1 and up[0][2] == pytest.approx(start[2]) and np.allclose(up[0][:2], 0.0)


@pytest.mark.parametrize(("override", "message"), [
    ("passivity=off", "'passivity' = 'off'.*tank with backend=robot"),
    ("stability=continuous", "'stability' = 'continuous'.*hold with backend=robot"),
])
def test_learning_on_a_robot_refuses_the_uncertified_modes(override, message):
    from imogic_jax.cli.train import compose_config

    with pytest.raises(ValueError, match=message):
        compose_config("backend=robot", "robot=sim", override)
