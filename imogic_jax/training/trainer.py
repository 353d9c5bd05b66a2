"""The training loop: Algorithm 1 of Khader et al. for `num_seeds` independent searches at once.

Per iteration, one jitted `vmap(ask)` samples N_s stable parameter sets per seed, one flat batch
of num_seeds x N_s rollouts runs on the chosen engine, and one jitted `vmap(tell)` updates every
seed's distribution. Host work (metrics, progress, checkpoints) happens between these compiled
chunks. The key of iteration i of seed s is `fold_in(PRNGKey(s), i)`, so a resumed run, a
single-seed run and one seed of a multi-seed run all draw the same samples.
"""

import json
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from imogic_jax import policy, search
from imogic_jax.rollout import Rollouts, make_rollout, stability_report
from imogic_jax.rollout.readings import as_jax, readings_from_mjdata
from imogic_jax.tasks import Observation, Task, make_task
from imogic_jax.training import artifacts, checkpoint
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.records import METRICS_FILE, progress_line, truncate_metrics

logger = logging.getLogger(__name__)

# V may rise above V_0 by integration error alone; beyond this fraction of V_0 a rollout counts
# as having gained energy.
ENERGY_RISE_TOLERANCE = 1e-3
# Keys of the configuration that a resumed run may change; any other must match the checkpoint's.
RESUMABLE_CHANGES = frozenset(
    {"iterations", "resume", "video", "figures", "checkpoints_to_keep", "deploy", "num_random_starts"}
)


class TrainState(NamedTuple):
    """What a checkpoint holds, with a leading (num_seeds,) axis on every leaf."""

    search: search.SearchState
    best_return: jax.Array  # (num_seeds,)  best single-rollout return so far
    best_params: policy.IMogicParams  # (num_seeds, ...) the parameters that achieved it


def start_observation(task: Task) -> Observation:
    """The task's observation at its nominal start, at rest."""
    data = mujoco.MjData(task.model)
    data.qpos[:] = task.initial_qpos()
    return task.observe(as_jax(readings_from_mjdata(task.model, data, task.site_id, task.body_id)))


def initial_search_state(config: TrainConfig, task: Task, search_config: search.SearchConfig) -> search.SearchState:
    """The paper's two initialisations (section V), from the config and the task's start."""
    observation = start_observation(task)
    dim = task.dim
    translation = min(dim, 3)
    inertia = np.asarray(observation.inertia)
    translational = (
        np.diag(search.reaching_stiffness(inertia, task.timing.duration))[:translation]
        if config.init_stiffness is None
        else config.init_stiffness
    )
    stiffness = np.full(dim, config.init_rotation_stiffness)
    stiffness[:translation] = translational
    stiffness = np.diag(stiffness)
    if config.init == "informative":
        return search.init_informative(
            search_config,
            inertia=inertia,
            base_stiffness=stiffness,
            initial_position=np.asarray(observation.s),
            dof=config.algo.informative_dof,
            sharpness_dof=config.algo.sharpness_dof,
            sharpness=config.algo.sharpness,
        )
    damping = (
        search.structured_critical_damping(search_config, inertia, stiffness)
        if config.init_damping is None
        else config.init_damping * np.eye(dim)
    )
    return search.init_uninformative(
        search_config,
        stiffness=stiffness,
        damping=damping,
        attractor_variance=config.algo.attractor_variance,
        sharpness=config.algo.sharpness,
    )


def _stack(trees: list[Any]) -> Any:
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


def _split_seeds(tree: Any, num_seeds: int) -> Any:
    return jax.tree.map(lambda leaf: leaf.reshape(num_seeds, -1, *leaf.shape[1:]), tree)


def _merge_seeds(tree: Any) -> Any:
    return jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), tree)


def _json_number(value: Any) -> float | None:
    """A float for metrics.jsonl; None (JSON null) where it is not finite (a skipped update)."""
    value = float(value)
    return value if np.isfinite(value) else None


class _Interrupt:
    """Turns SIGINT into a flag checked between iterations, so Ctrl-C saves and exits."""

    def __init__(self):
        self.requested = False

    def __enter__(self):
        self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:  # a second Ctrl-C: stop now
            signal.signal(signal.SIGINT, self._previous)
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("interrupt: finishing this iteration, saving, then stopping (Ctrl-C again to abort)")

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._previous)


class Trainer:
    """Holds what one run builds once (task, compiled functions, engine, checkpointer)."""

    def __init__(self, config: TrainConfig, run_dir: Path, *, log: Callable[[str], None] = print):
        self.config = config
        self.run_dir = Path(run_dir)
        self.log = log
        self.task = make_task(config.task, **config.task_options)
        self.search_config = search.SearchConfig(
            num_components=config.K,
            dim=self.task.dim,
            num_samples=config.num_samples,
            num_elites=config.num_elites,
            block_diagonal=self.task.dim == 6,
        )
        self.search_params = search.make_params(
            beta=config.beta,
            attractor_variance_floor=config.algo.attractor_variance_floor,
            max_dof=config.algo.max_dof,
        )
        self.num_seeds = config.num_seeds
        self.engine = make_rollout(
            self.task, backend=config.backend, num_rollouts=self.num_seeds * config.num_samples
        )
        self.initial_qpos = np.tile(self.task.initial_qpos(), (self.num_seeds * config.num_samples, 1))
        self._ask = jax.jit(jax.vmap(search.ask, in_axes=(0, 0, None)))
        self._tell = jax.jit(jax.vmap(search.tell, in_axes=(0, 0, 0, None)))
        self._stable = jax.jit(jax.vmap(policy.is_stable))
        self.checkpointer = checkpoint.Checkpointer(self.run_dir, keep=config.checkpoints_to_keep)

    # -- state ---------------------------------------------------------------------------------
    def fresh_state(self) -> TrainState:
        single = initial_search_state(self.config, self.task, self.search_config)
        if self.config.init_attractors is not None and self.config.K > 0:
            points = np.asarray(self.config.init_attractors, np.float32)
            if points.shape[1] != self.task.dim:
                raise ValueError(f"config key 'init_attractors' has points of {points.shape[1]} coordinates; "
                                 f"task {self.task.name} needs D = {self.task.dim}")
            single = single._replace(attractor_mean=jnp.asarray(points.reshape(-1)))
        mean = search.mean_params(single)
        return TrainState(
            search=_stack([single] * self.num_seeds),
            best_return=jnp.full((self.num_seeds,), -jnp.inf),
            best_params=_stack([mean] * self.num_seeds),
        )

    def meta(self, state: TrainState, iteration: int) -> dict[str, Any]:
        first_seed = jax.tree.map(lambda leaf: leaf[0], state)
        deploy = (
            search.mean_params(first_seed.search) if self.config.deploy == "mean" else first_seed.best_params
        )
        return {
            "task": self.task.name,
            "K": self.config.K,
            "D": self.task.dim,
            "seeds": list(self.config.seeds),
            "config": self.config.to_dict(),
            "deploy": self.config.deploy,
            "deploy_policy": checkpoint.params_to_json(deploy),
            "control_dt": self.task.timing.control_dt,
        }

    def restore(self) -> tuple[TrainState, int]:
        """The newest checkpoint of this run directory, after checking it belongs to this config."""
        latest = self.checkpointer.latest_iteration()
        if latest is None:
            raise checkpoint.CheckpointError(
                f"resume: no checkpoint in {self.checkpointer.directory}; start without resume, "
                "or point resume at a run directory that has checkpoints/"
            )
        meta = self.checkpointer.read_meta(latest)
        expected = {"task": self.task.name, "K": self.config.K, "D": self.task.dim, "seeds": list(self.config.seeds)}
        for key, value in expected.items():
            if meta.get(key) != value:
                raise checkpoint.CheckpointError(
                    f"resume: checkpoint {self.checkpointer.directory / str(latest)} has {key}={meta.get(key)!r}, "
                    f"this run has {key}={value!r}; resume it with the same task, K and seeds"
                )
        stored, current = meta["config"], self.config.to_dict()
        for key in sorted((set(stored) | set(current)) - RESUMABLE_CHANGES):
            if json.loads(json.dumps(stored.get(key))) != json.loads(json.dumps(current.get(key))):
                raise checkpoint.CheckpointError(
                    f"resume: the checkpoint was trained with {key}={stored.get(key)!r}, this run asks for "
                    f"{current.get(key)!r}; a resumed run may change only {', '.join(sorted(RESUMABLE_CHANGES))}"
                )
        if self.config.iterations < latest:
            raise checkpoint.CheckpointError(
                f"resume: the checkpoint has {latest} iterations done, more than iterations={self.config.iterations}"
            )
        state = self.checkpointer.restore(latest, self.fresh_state())
        try:
            search.check_state(state.search, self.search_params)
        except ValueError as error:
            raise checkpoint.CheckpointError(
                f"resume: checkpoint {self.checkpointer.directory / str(latest)} holds a search state that "
                f"could sample unstable parameters ({error}); refusing it"
            ) from error
        return state, latest

    # -- one iteration --------------------------------------------------------------------------
    def iteration_keys(self, iteration: int) -> jax.Array:
        return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(seed), iteration) for seed in self.config.seeds])

    def step(self, state: TrainState, iteration: int
             ) -> tuple[TrainState, policy.IMogicParams, Rollouts, dict[str, Any]]:
        """Iteration `iteration` (0-based): ask, roll out, tell."""
        population, search_state = self._ask(self.iteration_keys(iteration), state.search, self.search_params)
        flat = _merge_seeds(population)
        # The sampler cannot produce unstable parameters; this guard makes sure none is ever run.
        unstable = int(jnp.sum(~self._stable(flat)))
        if unstable:
            raise RuntimeError(f"iteration {iteration + 1}: {unstable} sampled parameter sets violate eq. (6); "
                               "nothing was rolled out (a corrupted search state?)")
        rollouts = self.engine(flat, self.initial_qpos)
        returns = rollouts.total_return.reshape(self.num_seeds, -1)
        search_state, metrics = self._tell(population, returns, search_state, self.search_params)
        finite_returns = jnp.where(jnp.isfinite(returns), returns, -jnp.inf)
        best_index = jnp.argmax(finite_returns, axis=1)
        iteration_best = jnp.take_along_axis(finite_returns, best_index[:, None], axis=1)[:, 0]
        improved = iteration_best > state.best_return
        picked = jax.tree.map(lambda leaf: leaf[jnp.arange(self.num_seeds), best_index], population)
        best_params = jax.tree.map(
            lambda new, old: jnp.where(improved.reshape(-1, *[1] * (new.ndim - 1)), new, old),
            picked,
            state.best_params,
        )
        state = TrainState(search_state, jnp.where(improved, iteration_best, state.best_return), best_params)
        return state, population, rollouts, jax.device_get(metrics)

    def records(self, metrics: dict[str, Any], rollouts: Rollouts, iteration: int, wall_s: float
                ) -> list[dict[str, Any]]:
        """One metrics.jsonl record per seed for iteration `iteration` (1-based: completed)."""
        per_seed = _split_seeds(rollouts, self.num_seeds)
        records = []
        for index, seed in enumerate(self.config.seeds):
            seed_rollouts = jax.tree.map(lambda leaf, i=index: np.asarray(leaf[i]), per_seed)
            report = stability_report(
                seed_rollouts, tolerance=ENERGY_RISE_TOLERANCE * np.abs(seed_rollouts.lyapunov[:, 0])
            )
            increase = seed_rollouts.energy_increase_max[~seed_rollouts.diverged]
            records.append({
                "iteration": iteration,
                "seed": seed,
                "rollouts": iteration * self.config.num_samples,
                "return_mean": _json_number(metrics["return_mean"][index]),
                "return_elite": _json_number(metrics["return_elite"][index]),
                "success_rate": float(np.mean(seed_rollouts.success)),
                "dof": {name: float(value[index]) for name, value in metrics["dof"].items()},
                "entropy": {name: float(value[index]) for name, value in metrics["entropy"].items()},
                "attractor_std": float(metrics["attractor_std"][index]),
                "sharpness_std": float(metrics["sharpness_std"][index]),
                "stability_violations": int(metrics["stability_violations"][index]),
                "energy_increase_max": float(np.max(increase, initial=0.0)),
                "energy_rises": report.num_energy_increase,
                "diverged": report.num_diverged,
                # Per rollout, the farthest the controlled point got from the goal (m): Fig. 8a.
                "distance_max": [
                    _json_number(value)
                    for value in np.max(np.linalg.norm(seed_rollouts.s[..., :3], axis=-1), axis=1)
                ],
                "update_skipped": bool(metrics["update_skipped"][index]),
                "wall_s": wall_s,
            })
        return records


def train(config: TrainConfig, run_dir: Path, *, log: Callable[[str], None] = print) -> dict[str, Any] | None:
    """Runs (or resumes) training in `run_dir`; returns the summary, or None if interrupted."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(config, run_dir, log=log)
    metrics_path = run_dir / METRICS_FILE
    if config.resume:
        state, done = trainer.restore()
        truncate_metrics(metrics_path, done)
        log(f"resuming {run_dir} after iteration {done}")
    else:
        if trainer.checkpointer.latest_iteration() is not None or metrics_path.exists():
            raise checkpoint.CheckpointError(
                f"{run_dir} already holds a run: pass resume=true to continue it, or use a new "
                "directory; nothing was overwritten"
            )
        state, done = trainer.fresh_state(), 0
        metrics_path.write_text("")
    started = time.perf_counter()
    with _Interrupt() as interrupt, metrics_path.open("a") as metrics_file:
        for iteration in range(done, config.iterations):
            tick = time.perf_counter()
            state, population, rollouts, metrics = trainer.step(state, iteration)
            records = trainer.records(metrics, rollouts, iteration + 1, time.perf_counter() - tick)
            # Metrics before the checkpoint: a kill in between leaves a record that resume drops.
            metrics_file.writelines(json.dumps(record) + "\n" for record in records)
            metrics_file.flush()
            if iteration == 0:
                artifacts.save_first_iteration(run_dir, population, rollouts)
            trainer.checkpointer.save(iteration + 1, state, trainer.meta(state, iteration + 1))
            log(progress_line(trainer.task.name, records, config.iterations))
            if interrupt.requested:
                log(f"interrupted after iteration {iteration + 1}: checkpoint saved; continue with "
                    f"resume={run_dir}")
                trainer.checkpointer.close()
                return None
    trainer.checkpointer.close()
    return artifacts.finish(trainer, state, wall_s=time.perf_counter() - started)
