"""Training through the Hydra configuration: outputs and their schema, resume, multi-seed
programs, multirun, and errors for bad input."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException

from imogic_jax import deployment, search
from imogic_jax.cli.train import compose_config
from imogic_jax.training import artifacts, checkpoint
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.records import read_metrics
from imogic_jax.training.trainer import train

REPO = Path(__file__).resolve().parents[2]
RECORD_KEYS = {
    "iteration", "seed", "rollouts", "return_mean", "return_elite", "success_rate", "dof", "entropy",
    "attractor_std", "sharpness_std", "stability_violations", "energy_increase_max", "energy_rises",
    "diverged", "update_skipped", "wall_s",
}
QUIET = ["video=false"]



def quiet_train(config: TrainConfig, run_dir: Path):
    return train(config, run_dir, log=lambda _line: None)


def latest_state(run_dir: Path):
    manager = checkpoint.Checkpointer(run_dir, keep=3)
    iteration = manager.latest_iteration()
    state = manager.restore(iteration)
    manager.close()
    return iteration, state


@pytest.mark.parametrize("task", ["block_task1", "block_task2", "block_task3", "peg_in_hole"])
def test_three_iterations_write_every_output(task, tmp_path, caplog):
    video = task == "block_task1"  # one task renders, where an offscreen OpenGL context exists
    config = compose_config(f"task={task}", "iterations=3", *([] if video else QUIET))
    summary = quiet_train(config, tmp_path)
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [record["iteration"] for record in records] == [1, 2, 3]
    for record in records:
        assert set(record) >= RECORD_KEYS, RECORD_KEYS - set(record)
        assert record["stability_violations"] == 0
        assert {"base_stiffness", "base_damping"} <= set(record["dof"])
        assert 0.0 <= record["success_rate"] <= 1.0
        assert len(record["distance_max"]) == config.num_samples
    assert [record["rollouts"] for record in records] == [15, 30, 45]
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored == json.loads(json.dumps(summary))
    # The summary is made from the records in memory; the file's records give the same one.
    from_file = artifacts.run_summary(config, read_metrics(tmp_path), stored["deployed_policy"], stored["wall_s"],
                                      loop_wall_s=stored["loop_wall_s"])
    assert json.loads(json.dumps(from_file)) == stored
    assert stored["training_wall_s"] <= stored["loop_wall_s"] <= stored["wall_s"]
    paths = artifacts.load_exploration(tmp_path)[config.seed]  # written by the background writer
    assert len(paths) == 3 and paths[0].shape[0] == config.num_samples
    for key in ("config", "final_success_rate", "best_success_rate", "iterations_to_80", "stability",
                "wall_s", "versions", "device"):
        assert key in stored
    assert stored["stability"]["violations"] == 0
    assert stored["stability"]["sampled_parameter_sets"] == 45
    params, meta = deployment.load_policy(tmp_path)
    assert meta["task"] == task and meta["K"] == config.K
    assert params.base_stiffness.shape == (meta["D"], meta["D"])
    for figure in ("learning_curve", "dof_growth", "exploration_std", "lyapunov", "impedance", "random_starts",
                   "exploration_extent"):
        assert (tmp_path / "figures" / f"{figure}.png").stat().st_size > 0, figure
    if task.startswith("block"):
        assert (tmp_path / "figures" / "potential.png").exists()
    if video:
        rendered = list((tmp_path / "figures").glob("rollout.*"))
        assert rendered or "no offscreen OpenGL context" in caplog.text
        assert all(path.stat().st_size > 0 for path in rendered)


def test_resume_after_an_interruption_equals_an_uninterrupted_run(tmp_path):
    uninterrupted, interrupted = tmp_path / "a", tmp_path / "b"
    quiet_train(compose_config("iterations=4", "figures=false", *QUIET), uninterrupted)
    quiet_train(compose_config("iterations=2", "figures=false", *QUIET), interrupted)
    # A kill between the metrics write and the checkpoint leaves a record that resume drops.
    with (interrupted / "metrics.jsonl").open("a") as file:
        file.write(json.dumps({"iteration": 3, "seed": 0}) + "\n")
    quiet_train(compose_config("iterations=4", "figures=false", "resume=true", *QUIET), interrupted)
    iteration_a, state_a = latest_state(uninterrupted)
    iteration_b, state_b = latest_state(interrupted)
    assert iteration_a == iteration_b == 4
    for leaf_a, leaf_b in zip(jax.tree.leaves(state_a), jax.tree.leaves(state_b), strict=True):
        np.testing.assert_array_equal(leaf_a, leaf_b)
    records = [json.loads(line) for line in (interrupted / "metrics.jsonl").read_text().splitlines()]
    assert [record["iteration"] for record in records] == [1, 2, 3, 4]


def test_checkpoints_every_n_iterations_and_a_resume_re_runs_the_rest_identically(tmp_path):
    uninterrupted, killed = tmp_path / "a", tmp_path / "b"
    quiet_train(compose_config("iterations=4", "checkpoint_every=2", "figures=false", *QUIET), uninterrupted)
    assert sorted(int(path.name) for path in (uninterrupted / "checkpoints").iterdir() if path.name.isdigit()) == [2, 4]
    # Killed after iteration 3's metrics: its newest checkpoint is that of iteration 2.
    quiet_train(compose_config("iterations=3", "checkpoint_every=2", "figures=false", *QUIET), killed)
    shutil.rmtree(killed / "checkpoints" / "3")
    (killed / "summary.json").unlink()
    quiet_train(compose_config("iterations=4", "checkpoint_every=2", "figures=false", "resume=true", *QUIET), killed)
    _, state_a = latest_state(uninterrupted)
    iteration_b, state_b = latest_state(killed)
    assert iteration_b == 4
    for leaf_a, leaf_b in zip(jax.tree.leaves(state_a), jax.tree.leaves(state_b), strict=True):
        np.testing.assert_array_equal(leaf_a, leaf_b)

    def records(run):
        return [{key: value for key, value in json.loads(line).items() if key != "wall_s"}
                for line in (run / "metrics.jsonl").read_text().splitlines()]

    assert records(killed) == records(uninterrupted) and [r["iteration"] for r in records(killed)] == [1, 2, 3, 4]


def test_a_search_gives_the_same_bits_alone_and_among_five_and_on_the_native_loop_over_a_full_run(tmp_path):
    """Seed invariance: block Task 2 at the paper's scale (50 iterations of 15 rollouts), seeds 0-4
    in one program against seeds 0 and 3 alone: every metric of every iteration, the final state
    and the deployed policy's evaluation are equal, bit for bit (the native engine computes each
    search's rollouts as one group; the ask and tell are vmapped over searches). Seed 3 alone runs
    on the native loop (`backend=native_loop`, a jitted call per control step), so it also gives
    the native engine's bits (one compiled program per rollout)."""
    quiet_train(compose_config("task=block_task2", "num_seeds=5", "figures=false", *QUIET), tmp_path / "five")
    for seed, index, backend in ((0, 0, "native"), (3, 3, "native_loop")):
        quiet_train(compose_config("task=block_task2", f"seed={seed}", f"backend={backend}", "figures=false", *QUIET),
                    tmp_path / str(seed))
        _, five = latest_state(tmp_path / "five")
        _, alone = latest_state(tmp_path / str(seed))
        for leaf_five, leaf_alone in zip(jax.tree.leaves(five), jax.tree.leaves(alone), strict=True):
            np.testing.assert_array_equal(leaf_five[index], leaf_alone[0])

        def records(run, seed=seed):
            return [{key: value for key, value in record.items() if key != "wall_s"}
                    for record in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
                    if record["seed"] == seed]

        assert len(records(tmp_path / str(seed))) == 50
        assert records(tmp_path / "five") == records(tmp_path / str(seed))
    summary_five = json.loads((tmp_path / "five" / "summary.json").read_text())
    summary_alone = json.loads((tmp_path / "0" / "summary.json").read_text())
    assert summary_five["deployed_policy"] == summary_alone["deployed_policy"]
    assert summary_five["final_success_rate"]["0"] == summary_alone["final_success_rate"]["0"]


def test_resume_refuses_missing_foreign_and_corrupted_checkpoints(tmp_path):
    with pytest.raises(deployment.CheckpointError, match="no checkpoint"):
        quiet_train(compose_config("iterations=1", "resume=true", *QUIET), tmp_path / "empty")
    run = tmp_path / "run"
    quiet_train(compose_config("iterations=1", "figures=false", *QUIET), run)
    metrics_before = (run / "metrics.jsonl").read_text()
    with pytest.raises(deployment.CheckpointError, match="K=2"):
        quiet_train(compose_config("iterations=2", "K=2", "resume=true", *QUIET), run)
    with pytest.raises(deployment.CheckpointError, match="task"):
        quiet_train(compose_config("iterations=2", "task=block_task2", "K=1", "resume=true", *QUIET), run)
    with pytest.raises(deployment.CheckpointError, match="beta"):
        quiet_train(compose_config("iterations=2", "beta=3", "resume=true", *QUIET), run)
    with pytest.raises(deployment.CheckpointError, match="already holds a run"):
        quiet_train(compose_config("iterations=2", *QUIET), run)
    for path in (run / "checkpoints" / "1" / "state").rglob("*"):
        if path.is_file():
            path.write_bytes(b"\0" * 16)
    with pytest.raises(deployment.CheckpointError, match="corrupted"):
        quiet_train(compose_config("iterations=2", "resume=true", *QUIET), run)
    assert (run / "metrics.jsonl").read_text() == metrics_before


def test_resume_refuses_a_search_state_that_could_sample_unstable_parameters(tmp_path):
    from imogic_jax.training.trainer import Trainer

    trainer = Trainer(compose_config("iterations=2", *QUIET), tmp_path)
    state = trainer.fresh_state()
    damaged = state.base_stiffness._replace(mean=-state.base_stiffness.mean)
    state = state._replace(base_stiffness=damaged)
    trainer.checkpointer.save(1, state, trainer.meta(state))
    with pytest.raises(deployment.CheckpointError, match="base_stiffness mean"):
        quiet_train(compose_config("iterations=2", "resume=true", *QUIET), tmp_path)


@pytest.mark.parametrize(
    "override,error,message",
    [
        ("K=-1", ValueError, "'K' = -1"),
        ("beta=0", ValueError, "'beta' = 0"),
        ("num_elites=20", ValueError, "'num_elites' = 20"),
        ("init=random", ValueError, "'init' = 'random'"),
        ("backend=gpu", MissingConfigException, "backend"),
        ("task=block_task9", MissingConfigException, "block_task9"),
        ("foo=1", ConfigCompositionException, "foo"),
        ("init_stiffness=null", ValueError, "'init_stiffness' = None"),
        ("init_attractors=[[0.1,0.2],[0.3,0.4]]", ValueError, "'init_attractors'"),
        ("task.reward.force_weight=-1", ValueError, "BlockReward.force_weight"),
        ("task.reward.bogus=1", ConfigCompositionException, "bogus"),
        ("checkpoint_every=0", ValueError, "'checkpoint_every' = 0"),
        ("seed=4294967296", ValueError, r"'seed' = 4294967296.*2\*\*32"),
    ],
)
def test_bad_config_is_rejected_naming_the_key(override, error, message):
    with pytest.raises(error, match=message):
        compose_config(override)


def test_iteration_keys_fold_the_iteration_into_each_seeds_key(tmp_path):
    from imogic_jax.training.trainer import Trainer

    trainer = Trainer(compose_config("seed=4294967290", "num_seeds=3", *QUIET), tmp_path)
    for iteration in (0, 7):
        expected = [jax.random.fold_in(jax.random.PRNGKey(seed), iteration) for seed in (4294967290, 4294967291,
                                                                                           4294967292)]
        np.testing.assert_array_equal(trainer.iteration_keys(iteration), np.stack(expected))
    trainer.close()


def test_bad_peg_reward_weights_are_rejected_naming_the_key():
    with pytest.raises(ValueError, match="PegReward.velocity_weight"):
        compose_config("task=peg_in_hole", "task.reward.velocity_weight=-0.1")


def test_an_initial_distribution_whose_mean_fails_the_certificate_is_refused_naming_it():
    from imogic_jax.tasks import make_task
    from imogic_jax.training.trainer import initial_state, run_hold_spec

    # A stiff spring with little damping overshoots within one 10 ms hold.
    config = compose_config("task=block_task2", "init_stiffness=20000", "init_damping=1")
    task = make_task(config.task, **config.task_options)
    with pytest.raises(ValueError, match=r"the initial distribution's mean.*kappa = .*each below 1"):
        initial_state(config, task, run_hold_spec(config, task))
    paper = compose_config("task=block_task2", "init_stiffness=20000", "init_damping=1", "stability=continuous")
    assert initial_state(paper, task).config.stability == "continuous"  # the paper's sampler does not check it


def test_attractor_waypoints_and_the_reaching_stiffness_enter_the_initial_state(tmp_path):
    from imogic_jax import search
    from imogic_jax.impedance_design import reaching_stiffness
    from imogic_jax.training.trainer import Trainer

    config = compose_config("task=block_task2", "K=2", "init_attractors=[[0.3,-0.4],[-0.1,0.0]]", *QUIET)
    state = Trainer(config, tmp_path / "a").fresh_state()
    np.testing.assert_allclose(state.attractor_mean[0], [0.3, -0.4, -0.1, 0.0], rtol=1e-6)
    np.testing.assert_allclose(state.best_params.attractors[0], [[0.3, -0.4], [-0.1, 0.0]], rtol=1e-6)
    with pytest.raises(ValueError, match="D = 2"):
        Trainer(compose_config("K=1", "init_attractors=[[0.1,0.2,0.3]]"), tmp_path / "b").fresh_state()
    peg = Trainer(compose_config("task=peg_in_hole", *QUIET), tmp_path / "c")
    inertia = peg.task.start_observation().inertia
    expected = reaching_stiffness(inertia, peg.task.timing.duration).diagonal()[:3]
    mean = search.mean_params(jax.tree.map(lambda leaf: leaf[0], peg.fresh_state()))
    np.testing.assert_allclose(np.diag(mean.base_stiffness)[:3], expected, rtol=1e-4)


def _cli(*arguments: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments.train", *arguments],
        cwd=cwd, capture_output=True, text=True, timeout=600,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def test_cli_rejects_bad_values_before_compiling(tmp_path):
    result = _cli("num_elites=20", "num_samples=15", cwd=tmp_path)
    assert result.returncode != 0
    assert "num_elites" in result.stderr and "[1, num_samples - 1 = 14]" in result.stderr
    assert "Traceback" not in result.stderr


def test_cli_multirun_makes_one_directory_per_job(tmp_path):
    result = _cli("--multirun", "K=1,2", "iterations=1", "figures=false", "video=false",
                  f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    jobs = sorted(path for path in (tmp_path / "sweep").iterdir() if path.is_dir() and path.name[0].isdigit())
    assert len(jobs) == 2
    assert [json.loads((job / "summary.json").read_text())["config"]["K"] for job in jobs] == [1, 2]


def test_a_certified_training_samples_and_deploys_only_certified_policies(tmp_path):
    from imogic_jax import hold
    from imogic_jax.training.trainer import Trainer

    config = compose_config("iterations=3", "num_seeds=2", "figures=false", *QUIET)
    assert config.stability == "hold" and config.passivity == "tank"
    trainer = Trainer(config, tmp_path / "direct")
    state = trainer.fresh_state()
    certify = jax.jit(jax.vmap(lambda p: hold.certificate(p, trainer.hold_spec).certified))
    for iteration in range(3):
        state, population, _, metrics = trainer.step(state, iteration)
        assert bool(jnp.all(certify(jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), population))))
        means = jax.vmap(search.mean_params)(state)
        assert bool(jnp.all(certify(means)))
        assert np.all((metrics["acceptance_rate"] > 0) & (metrics["acceptance_rate"] <= 1))
    trainer.checkpointer.close()
    quiet_train(config, tmp_path / "run")
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all(record["certificate_violations"] == 0 and record["stability_violations"] == 0 for record in records)
    assert all(record["gate_fraction"] is not None and record["tank_min"] is not None for record in records)
    params, meta = deployment.load_policy(tmp_path / "run")
    assert meta["certificate"]["certified"] and meta["certificate"]["failed"] == []
    assert max(meta["certificate"]["radii"]["T_substeps"].values()) < 1.0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stability"]["certificate_violations"] == 0 and summary["deployed_policy"]["certificate"]


def test_load_policy_refuses_a_policy_not_certified_for_the_rate(tmp_path):
    quiet_train(compose_config("iterations=1", "figures=false", *QUIET), tmp_path)
    params, _ = deployment.load_policy(tmp_path, control_dt=0.01)
    with pytest.raises(deployment.CheckpointError, match="fails the hold certificate at a control period of 200 ms"):
        deployment.load_policy(tmp_path, control_dt=0.2)
    _, meta = deployment.load_policy(tmp_path, control_dt=0.2, passivity=True)  # behind the passivity layer
    assert not meta["certificate"]["certified"] and meta["certificate"]["failed"]
    # A tampered checkpoint: the learned, hold-unstable Task 1 policy of the paper's sampler.
    fixture = json.loads((REPO / "tests" / "fixtures" / "task1_hold_unstable_policy.json").read_text())
    latest = max((tmp_path / "checkpoints").iterdir(), key=lambda path: int(path.name))
    stored = json.loads((latest / "meta" / "metadata").read_text())
    stored["deploy_policy"] = fixture["policy"]
    (latest / "meta" / "metadata").write_text(json.dumps(stored))
    with pytest.raises(deployment.CheckpointError, match="local_ratio"):
        deployment.load_policy(tmp_path)
    with pytest.raises(deployment.CheckpointError, match="control_dt = -1"):
        deployment.load_policy(tmp_path, control_dt=-1.0)


def test_hold_stability_reports_every_seed_of_a_run(tmp_path, capsys):
    from imogic_jax.cli import hold_stability

    quiet_train(compose_config("iterations=1", "num_seeds=2", "figures=false", *QUIET), tmp_path / "run")
    assert hold_stability.main([str(tmp_path), "--json", str(tmp_path / "report.json")]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| `")]
    assert len(rows) == 2  # one per seed
    cells = [cell.strip() for cell in rows[0].split("|")[1:-1]]
    assert cells[1] == "block_task1" and cells[4] == "yes"
    report = json.loads((tmp_path / "report.json").read_text())[0]
    assert len(report["certificates"]) == 2
    for mode in ("off", "tank"):
        assert report["free_motion"][mode]["converged"] == [hold_stability.FREE_MOTION_STARTS] * 2
    assert hold_stability.main([str(tmp_path / "nothing-here")]) == 2


def test_a_sweeps_console_lines_summarise_its_seeds():
    from imogic_jax.cli.train import seeds_text, success_text

    assert seeds_text(range(3)) == "seeds [0, 1, 2]"
    assert seeds_text(range(5, 1029)) == "seeds 5-1028 (1024)"
    assert success_text({"0": 1.0, "1": 0.5}) == "seed 0: 1.00, seed 1: 0.50"
    assert success_text({str(seed): seed / 20 for seed in range(20)}) == (
        "mean 0.47, median 0.50, min 0.00, max 0.95 over 20 seeds (each in summary.json)")


def test_host_values_reach_the_device_in_explicit_copies(tmp_path):
    """The search state, its parameters and the hold spec a run starts from, a checkpoint's meta
    item and the deployed policy are made on the host and copied with `jax.device_put`. JAX's
    transfer guard refuses the implicit copies of eager operations (`jnp.asarray` of a host
    array, indexing a device array), each a program compiled and loaded per shape: 95 programs
    in a run before, 30 after (BENCHMARKS.md, "The first iteration's programs")."""
    from imogic_jax.initialization import hold_spec
    from imogic_jax.training.trainer import Trainer, deploy_params

    trainer = Trainer(compose_config("iterations=1", *QUIET), tmp_path)
    try:
        state, population, rollouts, _ = trainer.step(trainer.fresh_state(), 0)
        returns = np.asarray(rollouts.total_return).reshape(1, -1)
        with jax.transfer_guard("disallow"):
            fresh = search.init_uninformative(state.config, stiffness=10.0, damping=9.0)
            spec = hold_spec(trainer.task)
            params = search.make_params(beta=1.0, hold=spec)
            meta = trainer.meta(state, population, returns)
            deploy = deploy_params(trainer.config, state)
    finally:
        trainer.close()
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves((fresh, spec, params)))
    assert meta["certificate"]["certified"] and meta["population_returns"] == returns[0].tolist()
    assert all(isinstance(leaf, np.ndarray) for leaf in deploy)
