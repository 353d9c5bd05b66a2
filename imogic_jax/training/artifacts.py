"""What a finished run leaves besides checkpoints.

The evaluation of the deployable policy, `summary.json`, the paper's figures and a rollout video.

Every function takes data (the run directory, the config, the task, parameters, records), never
a trainer, so that any ask/tell loop can produce the same outputs.
"""

import json
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from imogic_jax import policy
from imogic_jax.arrays import repeated
from imogic_jax.rollout import Layer, RolloutFn, Rollouts, make_rollout
from imogic_jax.rollout.step import DEFAULT_LAYER
from imogic_jax.tasks import Task
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.records import SUMMARY_FILE, device_description, read_metrics, versions

FIGURES_DIR = "figures"
FIRST_ITERATION_FILE = "first_iteration.npz"
SUCCESS_TARGET = 0.8
EXPLORATION_ITERATIONS = 10  # Fig. 8a: the first iterations, where stable exploration matters most
EXPLORATION_FILE = "exploration.npz"  # their end-effector paths, per seed and iteration

MetricsBySeed = dict[int, list[dict[str, Any]]]


def save_first_iteration(run_dir: Path, population: policy.IMogicParams, rollouts: Rollouts) -> None:
    """Keeps rollout 0 of the first seed's first iteration (Fig. 6a and 6d).

    The figures can then be drawn at the end even of a resumed run.

    Args:
        run_dir: the run directory.
        population: the first iteration's population, leaves (num_seeds, N_s, ...).
        rollouts: its rollouts, leading axis num_seeds * N_s.
    """
    directory = Path(run_dir) / FIGURES_DIR
    directory.mkdir(exist_ok=True)
    params = jax.tree.map(lambda leaf: np.asarray(leaf)[0, 0], population)
    np.savez(
        directory / FIRST_ITERATION_FILE,
        s=np.asarray(rollouts.s[0]),
        lyapunov=np.asarray(rollouts.lyapunov[0]),
        **{f"params_{name}": leaf for name, leaf in params._asdict().items()},
    )


def add_exploration(run_dir: Path, iteration: int, paths_by_seed: dict[int, np.ndarray]) -> None:
    """Adds iteration `iteration`'s end-effector paths to exploration.npz (the paper's Fig. 8a).

    Each (seed, iteration) is one member of the archive, appended: an iteration costs the
    writing of its own paths, not of the file so far (at 1024 searches of block Task 2 an
    iteration's paths are 37 MB). Paths already stored for `iteration` (a resume repeating it)
    are replaced.

    Args:
        run_dir: the run directory.
        iteration: 1-based; only the first `EXPLORATION_ITERATIONS` are kept.
        paths_by_seed: per seed, (rollouts, T + 1, 3) or (rollouts, T + 1, 2) positions of the
            controlled point in the goal frame (m), NaN after a rollout diverged.
    """
    if iteration > EXPLORATION_ITERATIONS:
        return
    path = Path(run_dir) / EXPLORATION_FILE
    members = {f"seed{seed}_iteration{iteration}.npy": np.asarray(paths, np.float32)
               for seed, paths in paths_by_seed.items()}
    if path.exists():
        with zipfile.ZipFile(path) as archive:
            repeated = not members.keys().isdisjoint(archive.namelist())
        if repeated:  # rare: rewritten without this iteration's old members, then replaced at once
            with np.load(path) as stored:
                kept = {f"{name}.npy": stored[name] for name in stored.files if f"{name}.npy" not in members}
            rewritten = path.with_name(f".{path.name}.rewrite")
            rewritten.unlink(missing_ok=True)
            _append_arrays(rewritten, {**kept, **members})
            rewritten.replace(path)
            return
    _append_arrays(path, members)


def _append_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Appends .npy members to a zip archive that np.load reads as .npz (created if absent)."""
    # Stored, not deflated: float32 paths shrink by about 11% at 16x the time (1.2 s against
    # 0.07 s for 1024 searches' iteration of block Task 2 on a 2-core CPU).
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_STORED) as archive:
        for name, array in arrays.items():
            with archive.open(name, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, array, allow_pickle=False)


def load_exploration(run_dir: Path) -> dict[int, list[np.ndarray]]:
    """exploration.npz by seed: the paths of iterations 1, 2, ... (each (rollouts, T + 1, axes))."""
    with np.load(Path(run_dir) / EXPLORATION_FILE) as stored:
        by_seed: dict[int, dict[int, np.ndarray]] = {}
        for key in stored.files:
            seed, iteration = key.removeprefix("seed").split("_iteration")
            by_seed.setdefault(int(seed), {})[int(iteration)] = stored[key]
    return {seed: [paths[i] for i in sorted(paths)] for seed, paths in by_seed.items()}


def _load_first_iteration(run_dir: Path) -> tuple[np.ndarray, np.ndarray, policy.IMogicParams] | None:
    path = Path(run_dir) / FIGURES_DIR / FIRST_ITERATION_FILE
    if not path.exists():
        return None
    with np.load(path) as stored:
        params = policy.IMogicParams(**{name: stored[f"params_{name}"] for name in policy.IMogicParams._fields})
        return stored["s"], stored["lyapunov"], params


def _first_reaching(values: list[float], target: float) -> int | None:
    return next((index + 1 for index, value in enumerate(values) if value >= target), None)


def success_outcomes(metrics_by_seed: MetricsBySeed, rollouts_per_iteration: int) -> dict[str, Any]:
    """summary.json's outcomes per seed: final and best success rate, iterations and rollouts to 80%."""
    success = {seed: [record["success_rate"] for record in records] for seed, records in metrics_by_seed.items()}
    reached = {seed: _first_reaching(values, SUCCESS_TARGET) for seed, values in success.items()}
    return {
        "final_success_rate": {str(seed): values[-1] for seed, values in success.items()},
        "best_success_rate": {str(seed): max(values) for seed, values in success.items()},
        "iterations_to_80": {str(seed): value for seed, value in reached.items()},
        "rollouts_to_80": {str(seed): None if value is None else value * rollouts_per_iteration
                           for seed, value in reached.items()},
    }


def run_summary(config: TrainConfig, metrics_by_seed: MetricsBySeed, evaluation: dict[str, Any],
                wall_s: float, loop_wall_s: float | None = None) -> dict[str, Any]:
    """summary.json's content: outcomes per seed, the stability counts, provenance.

    Args:
        config: the run's configuration.
        metrics_by_seed: the run's metrics.jsonl (`records.read_metrics`).
        evaluation: the deployed policy's evaluation (`evaluate_deployed`).
        wall_s: the run's wall time (s): its training loop and the final evaluation.
        loop_wall_s: of it, the training loop's (s): the iterations (each one's `wall_s` in the
            records) and the host's work between them (metrics lines, checkpoints).

    Returns:
        A JSON-ready dict.
    """
    all_records = [record for records in metrics_by_seed.values() for record in records]
    return {
        "config": config.to_dict(),
        "seeds": list(config.seeds),
        **success_outcomes(metrics_by_seed, config.num_samples),
        "final_ln_dof": {
            str(seed): {name: float(np.log(value)) for name, value in records[-1]["dof"].items()}
            for seed, records in metrics_by_seed.items()
        },
        "stability": {
            "sampled_parameter_sets": len(all_records) * config.num_samples,
            "violations": sum(record["stability_violations"] for record in all_records),
            "rollouts": len(all_records) * config.num_samples,
            "energy_rises": sum(record["energy_rises"] for record in all_records),
            "diverged": sum(record["diverged"] for record in all_records),
            "energy_increase_max": max(record["energy_increase_max"] for record in all_records),
            **_certificate_and_layer_totals(all_records),
        },
        "deployed_policy": evaluation,
        "training_wall_s": sum(record["wall_s"] for record in metrics_by_seed[config.seed]),
        "loop_wall_s": loop_wall_s,
        "wall_s": wall_s,
        "versions": versions(),
        "device": device_description(),
    }


def _certificate_and_layer_totals(records: list[dict[str, Any]]) -> dict[str, Any]:
    """The certified sampler's and the passivity layer's record over a run's metrics."""
    def values(key):
        return [record[key] for record in records if record.get(key) is not None]

    counts = values("certificate_violations")
    return {
        "certificate_violations": sum(counts) if len(counts) == len(records) else None,
        "acceptance_rate_min": min(values("acceptance_rate"), default=None),
        "acceptance_rate_mean": float(np.mean(values("acceptance_rate"))) if values("acceptance_rate") else None,
        "mean_step_min": min(values("mean_step"), default=None),
        "gate_fraction_mean": float(np.mean(values("gate_fraction"))) if values("gate_fraction") else None,
        "gate_fraction_max": max(values("gate_fraction"), default=None),
        "tank_min": min(values("tank_min"), default=None),
        "energy_output_max": max(values("energy_output_max"), default=None),
    }


def rollouts_from_starts(task: Task, params: policy.IMogicParams, *, backend: str, num_random_starts: int,
                         seed: int, layer: Layer = DEFAULT_LAYER, engine: Callable | None = None,
                         reuse: RolloutFn | None = None) -> Rollouts:
    """One parameter set from the nominal start (rollout 0) and from random starts (1, 2, ...).

    `engine`: one to use instead of a simulation engine (a robot: from the nominal start only).
    `reuse`: a built simulation engine of this task and layer (training's) that runs the starts
    when it has room for them, the rest of its batch repeating the nominal start; it saves
    building and compiling one for this batch size. An engine that computes its batch group by
    group (the native engine) runs them on the fewest whole groups instead, with the same
    compiled program and so the same numbers, on one device (a group or two are not worth
    splitting): on a CPU, the rest of a 64-search batch cost as much as a training iteration.
    """
    rng = np.random.default_rng(seed)
    random_starts = task.sample_initial_qpos(rng, num_random_starts) if engine is None else np.empty((0, task.model.nq))
    starts = np.concatenate([task.initial_qpos()[None], random_starts])
    num_starts = len(starts)
    if engine is None and reuse is not None and reuse.num_rollouts >= num_starts:
        rows = -(-num_starts // reuse.group_size) * reuse.group_size
        engine = reuse if reuse.group_size == 1 or rows == reuse.num_rollouts else make_rollout(
            task, backend=backend, num_rollouts=rows, layer=layer, group_size=reuse.group_size, sharding="never")
        starts = np.concatenate([starts, np.repeat(starts[:1], engine.num_rollouts - num_starts, axis=0)])
    elif engine is None:
        engine = make_rollout(task, backend=backend, num_rollouts=num_starts, layer=layer)
    batch = repeated(params, len(starts))
    # Only the starts' rows leave the device (training's batch at 1024 searches: some 100 MB of paths).
    return jax.device_get(jax.tree.map(lambda leaf: leaf[:num_starts], engine(batch, starts)))


def evaluate_deployed(rollouts: Rollouts, kind: str, certificate: dict[str, Any] | None = None) -> dict[str, Any]:
    """summary.json's `deployed_policy` from `rollouts_from_starts`' rollouts and its certificate."""
    return {
        "kind": kind,
        "certificate": certificate,
        "success_from_nominal_start": bool(rollouts.success[0]),
        "final_error_from_nominal_start_m": float(rollouts.final_error[0]),
        "return_from_nominal_start": float(rollouts.total_return[0]),
        "success_rate_from_random_starts": float(np.mean(rollouts.success[1:])) if len(rollouts.success) > 1 else None,
    }


def finish(run_dir: Path, config: TrainConfig, task: Task, deploy: policy.IMogicParams, *,
           wall_s: float, certificate: dict[str, Any] | None = None, engine: Callable | None = None,
           reuse: RolloutFn | None = None, metrics_by_seed: MetricsBySeed | None = None) -> dict[str, Any]:
    """Evaluates the deployed policy, draws the figures and the video, writes summary.json.

    Args:
        run_dir: the run directory (its metrics.jsonl is read).
        config: the run's configuration.
        task: the task.
        deploy: the deployed parameter set (one set, no batch axis).
        wall_s: the training loop's wall time (s).
        certificate: the deployed policy's hold certificate (`deployment.certify`), if any.
        engine: the engine that evaluates the deployed policy instead of a simulation (a robot:
            once, from its start).
        reuse: training's simulation engine, used for the evaluation where it has room.
        metrics_by_seed: the run's records as `records.read_metrics` gives them (the trainer's,
            in memory: at 1024 searches the file takes a second to parse); None: read.

    Returns:
        summary.json's content.
    """
    tick = time.perf_counter()
    run_dir = Path(run_dir)
    rollouts = rollouts_from_starts(task, deploy, backend=config.backend, num_random_starts=config.num_random_starts,
                                    seed=config.seed, layer=Layer.from_mode(config.passivity, config.tank_capacity),
                                    engine=engine, reuse=reuse)
    if metrics_by_seed is None:
        metrics_by_seed = read_metrics(run_dir)
    if config.figures:
        draw_figures(run_dir / FIGURES_DIR, task, metrics_by_seed[config.seed], metrics_by_seed, deploy, rollouts,
                     first=_load_first_iteration(run_dir))
    if config.video:
        from imogic_jax.training import video  # MuJoCo's renderer: only runs with a video load it

        video.render_rollout(task.model, np.asarray(rollouts.qpos[0]), run_dir / FIGURES_DIR / "rollout.gif",
                             fps=round(1.0 / task.timing.control_dt), camera="overview")
    summary = run_summary(config, metrics_by_seed, evaluate_deployed(rollouts, config.deploy, certificate),
                          wall_s + time.perf_counter() - tick, loop_wall_s=wall_s)
    (run_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    return summary


def draw_figures(directory: Path, task: Task, first_seed_records: list[dict[str, Any]],
                 metrics_by_seed: MetricsBySeed, deploy: policy.IMogicParams, rollouts: Rollouts, *,
                 first: tuple[np.ndarray, np.ndarray, policy.IMogicParams] | None) -> None:
    """The run's figures as PNG files in `directory`.

    Args:
        directory: where the files go.
        task: the task.
        first_seed_records: the first seed's metrics records (Fig. 8a from its first iterations).
        metrics_by_seed: every seed's records.
        deploy: the deployed parameter set.
        rollouts: `rollouts_from_starts` of `deploy`.
        first: the first iteration's rollout 0 (s, V, params) from `save_first_iteration`, or None.
    """
    from imogic_jax.training import figures  # matplotlib takes 0.4 s to import: only runs with figures pay it

    directory = Path(directory)
    dt = task.timing.control_dt
    figures.save(figures.learning_curve(metrics_by_seed), directory / "learning_curve.png")
    figures.save(figures.dof_growth(metrics_by_seed), directory / "dof_growth.png")
    figures.save(figures.exploration_std(metrics_by_seed), directory / "exploration_std.png")
    early = [
        np.array([value for value in record.get("distance_max", []) if value is not None])
        for record in first_seed_records[:EXPLORATION_ITERATIONS]
    ]
    if early and all(values.size for values in early):
        figures.save(figures.exploration_extent(early), directory / "exploration_extent.png")
    path_last = np.asarray(rollouts.s[0])
    stiffness, damping = jax.vmap(policy.impedance, in_axes=(None, 0))(deploy, path_last)
    figures.save(figures.impedance_along_rollout(
        np.asarray(stiffness), np.asarray(damping), dt,
        every=max(1, len(path_last) // 10), positions=path_last[:, :2] if task.dim == 2 else None,
    ), directory / "impedance.png")
    if first is not None:
        path_first, energy_first, params_first = first
        figures.save(figures.lyapunov_energy(energy_first, np.asarray(rollouts.lyapunov[0]), dt),
                     directory / "lyapunov.png")
        if task.dim == 2:
            figures.save(figures.potential_contour(params_first, path_first, deploy, path_last,
                                                   walls=task.walls_in_goal_frame), directory / "potential.png")
    if len(rollouts.success) > 1:
        figures.save(figures.trajectories_from_random_starts(
            np.asarray(rollouts.s[1:]), dt, success=np.asarray(rollouts.success[1:])
        ), directory / "random_starts.png")
