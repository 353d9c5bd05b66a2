"""Device invariance on the 2 host devices of `--xla_force_host_platform_device_count=2`: training
(the native loop's control step sharded over them, whole searches to each, 3 searches padded
to 4) gives the same metrics, bit for bit, as on one device over a full paper-scale run, and
MJX's sharded batch (padded too) the same rollouts. On one device `sharding=always` runs the
sharded programs with the plain ones' results; a batch too small to split warns and runs. (The
compiled native engine does not split its batch: test_validation.py.)"""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _train(out: Path, devices: int) -> list[dict]:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    result = subprocess.run(
        [sys.executable, "-m", "experiments.train", "task=block_task1", "backend=native_loop", "num_seeds=3",
         "video=false", "figures=false",
         f"hydra.run.dir={out}"], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "too few to split" not in result.stderr  # 3 searches over 2 devices: padded and sharded
    return [{key: value for key, value in json.loads(line).items() if key != "wall_s"}
            for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_one_and_two_host_devices_give_the_same_bits_over_a_full_run(tmp_path):
    one, two = _train(tmp_path / "one", 1), _train(tmp_path / "two", 2)
    assert len(one) == 150 and one == two  # 50 iterations x 3 seeds
    summaries = [json.loads((tmp_path / name / "summary.json").read_text()) for name in ("one", "two")]
    assert summaries[0]["deployed_policy"] == summaries[1]["deployed_policy"]


ROLLOUTS = """
import json, sys, warnings
import numpy as np
from imogic_jax.runtime import configure_runtime
configure_runtime()
import jax
from benchmarks.throughput import LEARNED, policy_set
from imogic_jax.rollout import make_rollout
from imogic_jax.tasks import make_task

def run(backend, num, sharding, group_size=None):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fn = make_rollout(task, backend=backend, num_rollouts=num, horizon=30, group_size=group_size,
                          sharding=sharding)
    rollouts = fn(policy_set(task, num, LEARNED["block_task2"]), np.tile(task.initial_qpos(), (num, 1)))
    return {"devices": len(rollouts.total_return.sharding.device_set) if backend == "mjx" else None,
            "returns": np.asarray(rollouts.total_return).tolist(), "s": np.asarray(rollouts.s).tolist(),
            "warnings": [str(w.message) for w in caught]}

task = make_task("block_task2")
runs = {"mjx": ("mjx", 3, "auto"), "mjx_always": ("mjx", 3, "always"),
        "native_one_group": ("native_loop", 4, "auto", 4), "native_always": ("native_loop", 4, "always", 2),
        "native_never": ("native_loop", 4, "never", 2)}
print(json.dumps({name: run(*runs[name]) for name in sys.argv[1:]}))
"""


def _rollouts(devices: int, *runs: str) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "PYTHONPATH": str(REPO)}
    result = subprocess.run([sys.executable, "-c", ROLLOUTS, *runs], cwd=REPO, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def _same(first: dict, second: dict) -> bool:
    return first["returns"] == second["returns"] and first["s"] == second["s"]


def test_the_engines_split_padded_batches_over_two_host_devices_with_the_same_results():
    one = _rollouts(1, "mjx", "mjx_always", "native_one_group", "native_always", "native_never")
    two = _rollouts(2, "mjx", "native_one_group", "native_always")
    # MJX: 3 rollouts padded to 4 over 2 devices; the same numbers as on one device.
    assert one["mjx"]["devices"] == 1 and two["mjx"]["devices"] == 2 and _same(one["mjx"], two["mjx"])
    # One device: the sharded programs (always) give the plain programs' numbers (auto: plain).
    assert _same(one["mjx_always"], one["mjx"]) and _same(one["native_always"], one["native_never"])
    assert _same(two["native_always"], one["native_never"])
    # One group of the native engine cannot split over two devices: it warns and runs on one.
    assert any("too few to split over 2 devices" in message for message in two["native_one_group"]["warnings"])
    assert not one["native_one_group"]["warnings"] and _same(one["native_one_group"], two["native_one_group"])
