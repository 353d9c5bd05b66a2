"""What a finished run leaves besides checkpoints: the evaluation of the deployable policy,
`summary.json`, the paper's figures and a rollout video."""

import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from imogic_jax import policy
from imogic_jax.rollout import Rollouts, make_rollout
from imogic_jax.training import checkpoint, figures, video
from imogic_jax.training.records import SUMMARY_FILE, device_description, read_metrics, versions

if TYPE_CHECKING:
    from imogic_jax.training.trainer import Trainer, TrainState

logger = logging.getLogger(__name__)

FIGURES_DIR = "figures"
FIRST_ITERATION_FILE = "first_iteration.npz"
SUCCESS_TARGET = 0.8
EXPLORATION_ITERATIONS = 10  # Fig. 8a: the first iterations, where stable exploration matters most


def _first(tree: Any) -> Any:
    return jax.tree.map(lambda leaf: np.asarray(leaf[0]), tree)


def save_first_iteration(run_dir: Path, population: policy.IMogicParams, rollouts: Rollouts) -> None:
    """Keeps rollout 0 of the first seed's first iteration (Fig. 6a and 6d), so that the figures
    can be drawn at the end even of a resumed run."""
    directory = Path(run_dir) / FIGURES_DIR
    directory.mkdir(exist_ok=True)
    params = _first(_first(population))
    np.savez(
        directory / FIRST_ITERATION_FILE,
        s=np.asarray(rollouts.s[0]),
        lyapunov=np.asarray(rollouts.lyapunov[0]),
        **{f"params_{name}": leaf for name, leaf in params._asdict().items()},
    )


def _load_first_iteration(run_dir: Path) -> tuple[np.ndarray, np.ndarray, policy.IMogicParams] | None:
    path = Path(run_dir) / FIGURES_DIR / FIRST_ITERATION_FILE
    if not path.exists():
        return None
    with np.load(path) as stored:
        params = policy.IMogicParams(**{name: stored[f"params_{name}"] for name in policy.IMogicParams._fields})
        return stored["s"], stored["lyapunov"], params


def _first_reaching(values: list[float], target: float) -> int | None:
    return next((index + 1 for index, value in enumerate(values) if value >= target), None)


def summarize(trainer: "Trainer", metrics_by_seed: dict[int, list[dict[str, Any]]], evaluation: dict[str, Any],
              wall_s: float) -> dict[str, Any]:
    config = trainer.config
    success = {seed: [record["success_rate"] for record in records] for seed, records in metrics_by_seed.items()}
    reached = {seed: _first_reaching(values, SUCCESS_TARGET) for seed, values in success.items()}
    all_records = [record for records in metrics_by_seed.values() for record in records]
    return {
        "config": config.to_dict(),
        "seeds": list(config.seeds),
        "final_success_rate": {str(seed): values[-1] for seed, values in success.items()},
        "best_success_rate": {str(seed): max(values) for seed, values in success.items()},
        "iterations_to_80": {str(seed): value for seed, value in reached.items()},
        "rollouts_to_80": {
            str(seed): None if value is None else value * config.num_samples for seed, value in reached.items()
        },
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
        },
        "deployed_policy": evaluation,
        "training_wall_s": sum(record["wall_s"] for record in metrics_by_seed[config.seed]),
        "wall_s": wall_s,
        "versions": versions(),
        "device": device_description(),
    }


def evaluate(trainer: "Trainer", params: policy.IMogicParams) -> tuple[Rollouts, np.ndarray]:
    """The deployable policy from the nominal start (rollout 0) and from random starts."""
    task, config = trainer.task, trainer.config
    rng = np.random.default_rng(config.seed)
    starts = np.concatenate([task.initial_qpos()[None], task.sample_initial_qpos(rng, config.num_random_starts)])
    engine = make_rollout(task, backend=config.backend, num_rollouts=len(starts))
    batch = jax.tree.map(lambda leaf: np.repeat(np.asarray(leaf)[None], len(starts), axis=0), params)
    return jax.device_get(engine(batch, starts)), starts


def finish(trainer: "Trainer", state: "TrainState", *, wall_s: float) -> dict[str, Any]:
    tick = time.perf_counter()
    run_dir, task = trainer.run_dir, trainer.task
    meta = trainer.meta(state, trainer.config.iterations)
    deploy = checkpoint.params_from_json(meta["deploy_policy"], dim=task.dim, num_components=trainer.config.K)
    rollouts, _ = evaluate(trainer, deploy)
    evaluation = {
        "kind": trainer.config.deploy,
        "success_from_nominal_start": bool(rollouts.success[0]),
        "final_error_from_nominal_start_m": float(rollouts.final_error[0]),
        "return_from_nominal_start": float(rollouts.total_return[0]),
        "success_rate_from_random_starts": float(np.mean(rollouts.success[1:])) if len(rollouts.success) > 1 else None,
    }
    metrics_by_seed = read_metrics(run_dir)
    if trainer.config.figures:
        draw_figures(trainer, metrics_by_seed, deploy, rollouts)
    if trainer.config.video:
        video.render_rollout(task.model, np.asarray(rollouts.qpos[0]), run_dir / FIGURES_DIR / "rollout.gif",
                             fps=round(1.0 / task.timing.control_dt), camera="overview")
    summary = summarize(trainer, metrics_by_seed, evaluation, wall_s + time.perf_counter() - tick)
    (run_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    return summary


def draw_figures(trainer: "Trainer", metrics_by_seed: dict[int, list[dict[str, Any]]],
                 deploy: policy.IMogicParams, rollouts: Rollouts) -> None:
    directory = trainer.run_dir / FIGURES_DIR
    directory.mkdir(exist_ok=True)
    dt = trainer.task.timing.control_dt
    figures.learning_curve(metrics_by_seed, directory / "learning_curve.png")
    figures.dof_growth(metrics_by_seed, directory / "dof_growth.png")
    figures.exploration_std(metrics_by_seed, directory / "exploration_std.png")
    early = [
        [value for value in record.get("distance_max", []) if value is not None]
        for record in metrics_by_seed[trainer.config.seed][:EXPLORATION_ITERATIONS]
    ]
    if early and all(early):
        figures.exploration_extent(early, directory / "exploration_extent.png")
    path_last = np.asarray(rollouts.s[0])
    stiffness, damping = jax.vmap(policy.impedance, in_axes=(None, 0))(deploy, path_last)
    figures.impedance_along_rollout(
        np.asarray(stiffness), np.asarray(damping), dt, directory / "impedance.png",
        every=max(1, len(path_last) // 10), positions=path_last[:, :2] if trainer.task.dim == 2 else None,
    )
    first = _load_first_iteration(trainer.run_dir)
    if first is not None:
        path_first, energy_first, params_first = first
        figures.lyapunov_energy(energy_first, np.asarray(rollouts.lyapunov[0]), dt, directory / "lyapunov.png")
        if trainer.task.dim == 2:
            figures.potential_contour(params_first, path_first, deploy, path_last, directory / "potential.png",
                                      walls=trainer.task.walls_in_goal_frame)
    if len(rollouts.success) > 1:
        figures.trajectories_from_random_starts(
            np.asarray(rollouts.s[1:]), dt, directory / "random_starts.png", success=np.asarray(rollouts.success[1:])
        )
