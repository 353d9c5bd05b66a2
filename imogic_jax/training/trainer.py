"""The training loop: Algorithm 1 of Khader et al. for `num_seeds` independent searches at once.

Per iteration, one jitted `vmap(ask)` samples N_s stable parameter sets per seed, one flat batch
of num_seeds x N_s rollouts runs on the chosen engine, and one jitted `vmap(tell)` updates every
seed's distribution. Host work (metrics, progress, checkpoints) happens between these compiled
chunks. The key of iteration i of seed s is `fold_in(PRNGKey(s), i)`, so a resumed run, a
single-seed run and one seed of a multi-seed run all draw the same samples.
"""

import contextlib
import functools
import json
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax import hold, policy, search
from imogic_jax.arrays import repeated
from imogic_jax.deployment import CheckpointError, certify, params_to_json, task_hold_record
from imogic_jax.initialization import hold_spec, initial_search_state
from imogic_jax.program_cache import cached_program
from imogic_jax.rollout import Layer, RolloutFn, Rollouts, make_rollout, resolve_backend
from imogic_jax.tasks import Task, make_task
from imogic_jax.training import artifacts, distributed
from imogic_jax.training.background import BackgroundWriter
from imogic_jax.training.checkpoint import Checkpointer
from imogic_jax.training.config import TrainConfig
from imogic_jax.training.records import METRICS_FILE, progress_line, truncate_metrics

logger = logging.getLogger(__name__)

# V may rise above V_0 by integration error alone; beyond this fraction of V_0 a rollout counts
# as having gained energy.
ENERGY_RISE_TOLERANCE = 1e-3
# Keys of the configuration that a resumed run may change; any other must match the checkpoint's.
RESUMABLE_CHANGES = frozenset(  # (not stability, passivity, ...: they change the algorithm)
    {"iterations", "resume", "video", "figures", "checkpoints_to_keep", "checkpoint_every", "deploy",
     "num_random_starts", "sharding"}
)


class SamplingExhaustedError(RuntimeError):
    """The certified sampler hit its cap: the search's mass is almost all outside the certificate."""


# Rounds of the certified sampler drawn at once on an accelerator, where a round is a short
# launch over the batch and the loop's steps, not the work, cost the time (one on a CPU).
ACCELERATOR_ROUNDS_PER_STEP = 16


def search_config(config: TrainConfig, task: Task) -> search.SearchConfig:
    """The static structure of the run's searches (block-diagonal Wisharts for the 6-D arm)."""
    return search.SearchConfig(
        num_components=config.K,
        dim=task.dim,
        num_samples=config.num_samples,
        num_elites=config.num_elites,
        block_diagonal=task.dim == 6,
        stability=config.stability,
        max_draw_rounds=config.search_algo.max_draw_rounds,
        rounds_per_step=1 if jax.default_backend() == "cpu" else ACCELERATOR_ROUNDS_PER_STEP,
    )


def run_hold_spec(config: TrainConfig, task: Task) -> hold.HoldSpec | None:
    """The hold certificate's spec of the run; None for a task without one.

    None is allowed only with stability=continuous, where the certificate is then not reported.
    """
    try:
        return hold_spec(task, margin=config.hold_margin)
    except ValueError:
        if config.stability == "hold":
            raise
        return None


def search_params(config: TrainConfig, spec: hold.HoldSpec | None) -> search.SearchParams:
    """The traced hyperparameters of the run's searches."""
    return search.make_params(
        beta=config.beta,
        attractor_variance_floor=config.search_algo.attractor_variance_floor,
        max_dof=config.search_algo.max_dof,
        hold=spec if config.stability == "hold" else None,
    )


def initial_state(config: TrainConfig, task: Task, spec: hold.HoldSpec | None = None) -> search.SearchState:
    """One search's initial state, from the config's initialisation keys."""
    algo = config.search_algo
    return initial_search_state(
        task,
        search_config(config, task),
        init=config.init,
        stiffness=config.init_stiffness,
        rotation_stiffness=config.init_rotation_stiffness,
        damping=config.init_damping,
        attractors=config.init_attractors,
        informative_dof=algo.informative_dof,
        sharpness_dof=algo.sharpness_dof,
        sharpness=algo.sharpness,
        attractor_variance=algo.attractor_variance,
        hold=spec,
    )


def deploy_params(config: TrainConfig, state: search.SearchState) -> policy.IMogicParams:
    """The deterministic policy of the first seed (leading axis num_seeds), as NumPy arrays.

    The distribution mean, or the best elite with `deploy=best_elite`.
    """
    first_seed = jax.tree.map(lambda leaf: leaf[0], jax.device_get(state))
    return search.mean_params(first_seed) if config.deploy == "mean" else first_seed.best_params


def _certified_members(population: policy.IMogicParams, spec: hold.HoldSpec) -> Any:
    """Whether each member of `population` ((P, ...) leaves) passes the hold certificate, (P,)."""
    return jax.vmap(lambda member: hold.certificate(member, spec).certified)(population)


# fold_in(key_s, i) of every seed's key in one call: eager calls, one per seed, took 0.26 s an
# iteration at 1024 seeds on a 2-core CPU, and most of the 1.4 s of an iteration's ask on an
# H200, where the sampler itself takes 24 ms (BENCHMARKS.md).
_fold_iteration = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)))


def _on_device(tree: Any) -> Any:
    """`tree`'s leaves committed to this process's first device."""
    return jax.device_put(tree, jax.local_devices()[0])


def _split_seeds(tree: Any, num_seeds: int) -> Any:
    return jax.tree.map(lambda leaf: leaf.reshape(num_seeds, -1, *leaf.shape[1:]), tree)


def merge_seeds(tree: Any) -> Any:
    """Leaves (num_seeds, N_s, ...) as one batch (num_seeds * N_s, ...), seed after seed."""
    return jax.tree.map(lambda leaf: leaf.reshape(-1, *leaf.shape[2:]), tree)


def _count_or_none(value: Any) -> int | None:
    return None if value < 0 else int(value)


@functools.partial(jax.jit, static_argnums=1)
def _per_seed_figures(rollouts: Rollouts, num_seeds: int) -> dict[str, jax.Array]:
    """Each seed's figures of its rollouts (leaves (num_seeds * N_s, ...)), diverged ones left out.

    Returns (num_seeds,) arrays (distance_max: (num_seeds, N_s)); a figure over no rollout is
    +-inf or NaN, which the records write as null. Vectorised over the seeds, and computed where
    the rollouts are, so that only the figures (kilobytes) leave a GPU, not the 1024 searches'
    paths (tens of megabytes: the records took 0.21 s an iteration on an H200 when they did).
    """
    rollouts = _split_seeds(rollouts, num_seeds)
    kept = ~rollouts.diverged
    initial = jnp.abs(rollouts.lyapunov[..., 0])

    def largest(values, empty=-jnp.inf):
        return jnp.max(jnp.where(kept, values, empty), axis=1, initial=empty)

    num_kept = jnp.sum(kept, axis=1)
    gate_fraction = jnp.sum(jnp.where(kept, rollouts.gate_fraction, 0.0), axis=1) / num_kept
    return {
        "success_rate": jnp.mean(rollouts.success, axis=1),
        # The passivity layer's record: the energy the controller put out and the lowest tank, / V_0.
        "energy_output_max": largest(rollouts.energy_output / jnp.where(initial > 0, initial, 1.0)),
        "tank_min": -largest(-rollouts.tank_min),
        "gate_fraction": jnp.where(num_kept > 0, gate_fraction, jnp.nan),
        "wrench_change_max": largest(rollouts.wrench_change_max),
        "energy_increase_max": largest(rollouts.energy_increase_max, empty=0.0),
        # Energy rises: V above V_0 by more than the tolerance (integration error alone).
        "energy_rises": jnp.sum(kept & (rollouts.energy_increase_max > ENERGY_RISE_TOLERANCE * initial), axis=1),
        "diverged": jnp.sum(rollouts.diverged, axis=1),
        # Per rollout, the farthest the controlled point got from the goal (m): Fig. 8a.
        "distance_max": jnp.max(jnp.linalg.norm(rollouts.s[..., :3], axis=-1), axis=2),
    }


def _json_numbers(values: Any) -> list:
    """`values` (any shape) as nested lists of floats, None (JSON null) where not finite."""
    values = np.asarray(values, np.float64)
    return np.asarray(np.where(np.isfinite(values), values, None)).tolist()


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

    def _handle(self, _signum, _frame):
        if self.requested:  # a second Ctrl-C: stop now
            signal.signal(signal.SIGINT, self._previous)
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("interrupt: finishing this iteration, saving, then stopping (Ctrl-C again to abort)")

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._previous)


class Trainer:
    """Holds what one run builds once (task, compiled functions, engine, checkpointer)."""

    def __init__(self, config: TrainConfig, run_dir: Path, *, log: Callable[[str], None] = print,
                 engine: Callable[..., Rollouts] | None = None):
        """Builds the run's task, compiled functions, checkpointer and engine.

        `engine` rolls out instead of the configured backend (a stand-in for benchmarks of the
        loop itself); it is called as a `RolloutFn` of num_seeds * N_s rollouts is.
        """
        self.config = config
        self.run_dir = Path(run_dir)
        self.log = log
        self.task = make_task(config.task, **config.task_options)
        self.hold_spec = run_hold_spec(config, self.task)
        self.search_params = search_params(config, self.hold_spec)
        self.num_seeds = config.num_seeds
        # This process's searches (all of them in a single-process run).
        self.local_seeds = config.seeds[distributed.local_seeds(config.num_seeds)]
        self.num_local = len(self.local_seeds)
        self._seed_keys = jnp.stack([jax.random.PRNGKey(seed) for seed in self.local_seeds])  # (num_local, 2)
        self.layer = Layer.from_mode(config.passivity, config.tank_capacity)
        self.initial_qpos = np.tile(self.task.initial_qpos(), (self.num_local * config.num_samples, 1))
        # Traced once per machine and code version, then loaded (program_cache).
        self._ask = cached_program(jax.vmap(search.ask, in_axes=(0, 0, None)), name="trainer.ask")
        self._tell = cached_program(jax.vmap(search.tell, in_axes=(0, 0, 0, None)), name="trainer.tell")
        self._stable = cached_program(jax.vmap(policy.is_stable), name="trainer.is_stable")
        self._certified = cached_program(_certified_members, name="trainer.certified")
        self._hold_record: dict[str, Any] | None = None
        self.checkpointer = Checkpointer(self.run_dir, keep=config.checkpoints_to_keep)
        try:  # last: on a robot it starts the session, which close() ends
            self.engine = self._make_engine() if engine is None else engine
        except BaseException:
            self.checkpointer.close()
            raise

    def _make_engine(self) -> Callable[..., Rollouts]:
        config = self.config
        if config.backend == "robot":
            from imogic_jax.executor.robot_rollouts import RobotRollouts

            assert config.robot is not None and config.limits is not None  # TrainConfig checks
            return RobotRollouts(self.task, robot=config.robot, limits=config.limits, layer=self.layer,
                                 run_dir=self.run_dir, log=self.log)
        # One group per search: on the native engine a search's rollouts are then the same bits
        # whether it runs alone or with others (seed invariance).
        return make_rollout(self.task, backend=config.backend, num_rollouts=self.num_local * config.num_samples,
                            layer=self.layer, group_size=config.num_samples, sharding=config.sharding)

    def close(self) -> None:
        """Closes the checkpointer and, on a robot, ends the session (STOP)."""
        self.checkpointer.close()
        close = getattr(self.engine, "close", None)
        if close is not None:
            close()

    # -- state ---------------------------------------------------------------------------------
    def fresh_state(self) -> search.SearchState:
        """Every seed's initial search state, stacked (leading axis num_seeds), on the default device.

        Committed to it as `tell`'s results are, so that the first `ask` runs the program later
        ones run (a saved program loads once per input signature: `program_cache`).
        """
        return _on_device(repeated(initial_state(self.config, self.task, self.hold_spec), self.num_local))

    def meta(self, state: search.SearchState, population: policy.IMogicParams | None = None,
             returns: np.ndarray | None = None) -> dict[str, Any]:
        """The checkpoint's JSON item: what the run is, and the policies it can deploy.

        Args:
            state: every seed's search state after the iteration.
            population: the iteration's population, (num_seeds, N_s, ...) leaves; its first
                seed's members are stored (`deployment.stored_policy` by index).
            returns: their returns, (num_seeds, N_s).
        """
        # On the host, at once: indexing device arrays leaf by leaf ran a program per index.
        state, population = jax.device_get((state, population))
        first_seed = jax.tree.map(lambda leaf: leaf[0], state)
        deploy = deploy_params(self.config, state)
        members = [] if population is None else [
            params_to_json(jax.tree.map(lambda leaf, i=index: leaf[0, i], population))
            for index in range(int(population.sharpness.shape[1]))]
        return {
            "task": self.task.name,
            "K": self.config.K,
            "D": self.task.dim,
            "seeds": list(self.config.seeds),
            "config": self.config.to_dict(),
            "deploy": self.config.deploy,
            "deploy_policy": params_to_json(deploy),
            "policies": {"mean": params_to_json(search.mean_params(first_seed)),
                         "best_elite": params_to_json(first_seed.best_params)},
            "population": members,
            "population_returns": [] if returns is None else [_json_number(value) for value in returns[0]],
            "control_dt": self.task.timing.control_dt,
            **self._certificate_meta(deploy),
        }

    def _certificate_meta(self, deploy: policy.IMogicParams) -> dict[str, Any]:
        """The checkpoint's `hold` record and the deployed policy's certificate.

        Empty for a task without inertia samples.
        """
        if self.hold_spec is None:
            return {}
        if self._hold_record is None:
            self._hold_record = task_hold_record(self.task, margin=self.config.hold_margin)
        return {"hold": self._hold_record, "certificate": certify(deploy, self._hold_record)}

    def restore(self) -> tuple[search.SearchState, int]:
        """The newest checkpoint of this run directory, after checking it belongs to this config."""
        latest = self.checkpointer.latest_iteration()
        if latest is None:
            raise CheckpointError(
                f"resume: no checkpoint in {self.checkpointer.directory}; start without resume, "
                "or point resume at a run directory that has checkpoints/"
            )
        meta = self.checkpointer.read_meta(latest)
        expected = {"task": self.task.name, "K": self.config.K, "D": self.task.dim, "seeds": list(self.config.seeds)}
        for key, value in expected.items():
            if meta.get(key) != value:
                raise CheckpointError(
                    f"resume: checkpoint {self.checkpointer.directory / str(latest)} has {key}={meta.get(key)!r}, "
                    f"this run has {key}={value!r}; resume it with the same task, K and seeds"
                )
        # A key the checkpoint's version did not have yet counts as its default.
        defaults = TrainConfig.defaults()
        stored, current = {**defaults, **meta["config"]}, self.config.to_dict()
        for key in sorted((set(stored) | set(current)) - RESUMABLE_CHANGES):
            if json.loads(json.dumps(stored.get(key))) != json.loads(json.dumps(current.get(key))):
                raise CheckpointError(
                    f"resume: the checkpoint was trained with {key}={stored.get(key)!r}, this run asks for "
                    f"{current.get(key)!r}; a resumed run may change only {', '.join(sorted(RESUMABLE_CHANGES))}"
                )
        if self.config.iterations < latest:
            raise CheckpointError(
                f"resume: the checkpoint has {latest} iterations done, more than iterations={self.config.iterations}"
            )
        state = self.checkpointer.restore(latest, self.fresh_state())
        try:
            search.check_state(state, self.search_params)
        except ValueError as error:
            raise CheckpointError(
                f"resume: checkpoint {self.checkpointer.directory / str(latest)} holds a search state that "
                f"could sample unstable parameters ({error}); refusing it"
            ) from error
        return _on_device(state), latest

    # -- one iteration --------------------------------------------------------------------------
    def iteration_keys(self, iteration: int) -> jax.Array:
        """One PRNG key per seed for iteration `iteration` (0-based)."""
        return _fold_iteration(self._seed_keys, iteration)

    def ask(self, state: search.SearchState, iteration: int) -> tuple[policy.IMogicParams, search.SearchState]:
        """Iteration `iteration`'s population (leaves (num_seeds, N_s, ...)) from the certified sampler.

        Raises SamplingExhaustedError where a seed's sampler hit its cap of rounds.
        """
        population, state = self._ask(self.iteration_keys(iteration), state, self.search_params)
        if np.asarray(state.exhausted).any():
            acceptance = self.config.num_samples / np.asarray(state.draws)
            raise SamplingExhaustedError(
                f"iteration {iteration + 1}: the certified sampler found no parameter set passing the hold "
                f"certificate for some members within algo.max_draw_rounds = {self.config.search_algo.max_draw_rounds} "
                f"rounds (acceptance per seed {np.round(acceptance, 5).tolist()}): the search distribution's mass "
                "is almost all outside the certified set. Nothing was rolled out; the checkpoint of the last "
                "iteration holds the state")
        return population, state

    def guard(self, flat: policy.IMogicParams, iteration: int) -> tuple[np.ndarray, np.ndarray]:
        """Re-checks every sampled set (leaves (num_seeds * N_s, ...)) before it may be rolled out.

        Returns the counts per seed of sets violating eq. (6) and of sets failing the hold
        certificate (-1 for a task without one); raises where any would be run.
        """
        # The sampler cannot produce unstable parameters; these guards make sure none is ever run.
        violations = (~np.asarray(self._stable(flat))).reshape(self.num_local, -1).sum(axis=1)
        if violations.any():
            raise RuntimeError(f"iteration {iteration + 1}: {int(violations.sum())} sampled parameter sets violate "
                               "eq. (6); nothing was rolled out (a corrupted search state?)")
        uncertified = (np.full(self.num_local, -1) if self.hold_spec is None else
                       (~np.asarray(self._certified(flat, self.hold_spec))).reshape(self.num_local, -1).sum(axis=1))
        if self.config.stability == "hold" and uncertified.any():
            raise RuntimeError(f"iteration {iteration + 1}: {int(uncertified.sum())} sampled parameter sets fail the "
                               "hold certificate; nothing was rolled out (a corrupted search state?)")
        return violations, uncertified

    def tell(self, population: policy.IMogicParams, rollouts: Rollouts, state: search.SearchState
             ) -> tuple[search.SearchState, dict[str, Any]]:
        """The searches' update from the population's rollouts; the new state and its metrics."""
        # Through the host (num_seeds x N_s numbers): the update then sees the same input whatever
        # the engine's output sharding, and compiles once (a sharded engine's outputs carry their
        # mesh, which an update's state would inherit, so that the next ask compiled again).
        returns = np.asarray(rollouts.total_return).reshape(self.num_local, -1)
        return self._tell(population, returns, state, self.search_params)

    def step(self, state: search.SearchState, iteration: int
             ) -> tuple[search.SearchState, policy.IMogicParams, Rollouts, dict[str, Any]]:
        """Iteration `iteration` (0-based): ask, guard, roll out, tell.

        Returns the new state, the population, its rollouts and the host metrics (with
        `stability_violations` per seed).
        """
        population, state = self.ask(state, iteration)
        flat = merge_seeds(population)
        violations, uncertified = self.guard(flat, iteration)
        rollouts = self.engine(flat, self.initial_qpos)
        state, metrics = self.tell(population, rollouts, state)
        return state, population, rollouts, {**jax.device_get(metrics), "stability_violations": violations,
                                             "certificate_violations": uncertified}

    def iteration_records(self, metrics: dict[str, Any], rollouts: Rollouts, iteration: int, wall_s: float
                ) -> list[dict[str, Any]]:
        """One metrics.jsonl record per seed for iteration `iteration` (1-based: completed)."""
        # The per-seed figures, computed where the rollouts are and brought over at once, then
        # Python lists: the loop below only picks each seed's entries.
        figures = jax.device_get(_per_seed_figures(rollouts, self.num_seeds))
        nullable = {name: _json_numbers(figures[name]) for name in
                    ("energy_output_max", "tank_min", "gate_fraction", "wrench_change_max", "distance_max")}
        nullable.update({name: _json_numbers(metrics[name]) for name in ("return_mean", "return_elite")})
        exact = {name: np.asarray(metrics[name]).tolist() for name in
                 ("attractor_std", "sharpness_std", "stability_violations", "certificate_violations",
                  "acceptance_rate", "mean_step", "update_skipped")}
        exact.update({name: np.asarray(figures[name]).tolist() for name in
                      ("success_rate", "energy_increase_max", "energy_rises", "diverged")})
        factors = {group: {name: np.asarray(value).tolist() for name, value in metrics[group].items()}
                   for group in ("dof", "entropy")}
        records = []
        for index, seed in enumerate(self.config.seeds):
            records.append({
                "iteration": iteration,
                "seed": seed,
                "rollouts": iteration * self.config.num_samples,
                "return_mean": nullable["return_mean"][index],
                "return_elite": nullable["return_elite"][index],
                "success_rate": exact["success_rate"][index],
                **{group: {name: values[index] for name, values in by_name.items()}
                   for group, by_name in factors.items()},
                "attractor_std": exact["attractor_std"][index],
                "sharpness_std": exact["sharpness_std"][index],
                "stability_violations": exact["stability_violations"][index],
                # Sampled sets failing the hold certificate (0 with stability=hold; null: not
                # reported, the task has no inertia samples).
                "certificate_violations": _count_or_none(exact["certificate_violations"][index]),
                "acceptance_rate": exact["acceptance_rate"][index],
                "mean_step": exact["mean_step"][index],
                **{name: nullable[name][index]
                   for name in ("energy_output_max", "tank_min", "gate_fraction", "wrench_change_max")},
                "energy_increase_max": exact["energy_increase_max"][index],
                "energy_rises": exact["energy_rises"][index],
                "diverged": exact["diverged"][index],
                # Per rollout, the farthest the controlled point got from the goal (m): Fig. 8a.
                "distance_max": nullable["distance_max"][index],
                "update_skipped": exact["update_skipped"][index],
                "wall_s": wall_s,
            })
        return records


def learned(config: TrainConfig, history: list[list[dict[str, Any]]]) -> bool:
    """The paper's stopping condition (sec. V-C) after the last iteration of `history`.

    At least `stop_successes` successful rollouts in the last iteration of every seed, and the mean
    return plateaued: over the last `stop_plateau_iterations` + 1 iterations it varied by at most
    `stop_plateau_tolerance` times its mean magnitude. `history` holds one list of per-seed records
    per iteration.
    """
    window = config.stop_plateau_iterations + 1
    if config.stop_successes is None or len(history) < window:
        return False
    for seed_index in range(config.num_seeds):
        last = history[-1][seed_index]
        if round(last["success_rate"] * config.num_samples) < config.stop_successes:
            return False
        returns = [records[seed_index]["return_mean"] for records in history[-window:]]
        if any(value is None for value in returns):
            return False
        if max(returns) - min(returns) > config.stop_plateau_tolerance * abs(float(np.mean(returns))):
            return False
    return True


def train(config: TrainConfig, run_dir: Path, *, log: Callable[[str], None] = print,
          engine: Callable[..., Rollouts] | None = None) -> dict[str, Any] | None:
    """Runs (or resumes) training in `run_dir`; returns the summary, or None if interrupted.

    Args:
        config: the validated configuration.
        run_dir: where metrics.jsonl, summary.json, checkpoints/ and figures/ go.
        log: receives one progress line per iteration.
        engine: rolls out instead of the configured backend (`Trainer`), also in the final
            evaluation, from the nominal start only.

    Returns:
        summary.json's content, or None when Ctrl-C stopped the run (a checkpoint was saved).
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    tick = time.perf_counter()
    trainer = Trainer(config, run_dir, log=log, engine=engine)
    if isinstance(trainer.engine, RolloutFn):  # (a robot's session logs its own start)
        log(f"{trainer.engine.num_rollouts} rollouts an iteration on the {resolve_backend(config.backend)} engine, "
            f"set up in {time.perf_counter() - tick:.1f} s")
    try:
        return _train(trainer, config, run_dir, log)
    finally:
        trainer.close()


def _train(trainer: Trainer, config: TrainConfig, run_dir: Path, log: Callable[[str], None]) -> dict[str, Any] | None:
    metrics_path = run_dir / METRICS_FILE
    primary = distributed.is_primary()  # process 0 writes the run's files (every process of one alone)
    if not primary:
        state, done = trainer.fresh_state(), 0  # TrainConfig refuses resume across processes
    elif (config.resume and trainer.checkpointer.latest_iteration() is None
            and (config.backend == "robot" or metrics_path.exists())):
        # Stopped before its first checkpoint: the iterations run again, identically (on a robot
        # the finished rollouts come from its journal).
        state, done = trainer.fresh_state(), 0
        metrics_path.write_text("")
        log(f"resuming {run_dir} before its first checkpoint: its iterations run again from the start"
            + (" (finished rollouts from the robot's journal)" if config.backend == "robot" else ""))
    elif config.resume:
        state, done = trainer.restore()
        truncate_metrics(metrics_path, done)
        log(f"resuming {run_dir} after iteration {done}")
    else:
        if trainer.checkpointer.latest_iteration() is not None or metrics_path.exists():
            raise CheckpointError(
                f"{run_dir} already holds a run: pass resume=true to continue it, or use a new "
                "directory; nothing was overwritten"
            )
        state, done = trainer.fresh_state(), 0
        metrics_path.write_text("")
    started = time.perf_counter()
    history = _records_by_iteration(metrics_path) if primary else []
    saved = done
    local_state, state = state, distributed.gather(state)  # this process's searches; every search
    # (The writer leaves the block first: its last writes are done before the file closes. It
    # starts its thread at its first write: on a process that writes nothing, never.)
    with (_Interrupt() as interrupt, (metrics_path.open("a") if primary else contextlib.nullcontext()) as metrics_file,
          BackgroundWriter() as writer):
        for iteration in range(done, config.iterations):
            tick = time.perf_counter()
            try:
                local_state, population, rollouts, metrics = trainer.step(local_state, iteration)
            except Exception:
                if primary and iteration > saved:  # keep the iterations done since the last checkpoint
                    writer.wait()
                    trainer.checkpointer.save(iteration, state, trainer.meta(state))
                raise
            # Every search's results on every process (one process: as they are).
            state, population, rollouts, metrics = distributed.gather((local_state, population, rollouts, metrics))
            records = trainer.iteration_records(metrics, rollouts, iteration + 1, time.perf_counter() - tick)
            history.append(records)
            stopping = learned(config, history)
            if primary:
                assert metrics_file is not None
                writer.submit(_write_records, metrics_file, records)
                if iteration == 0:
                    artifacts.save_first_iteration(run_dir, population, rollouts)
                if iteration < artifacts.EXPLORATION_ITERATIONS:  # (the paths leave the device only then)
                    writer.submit(_write_exploration, run_dir, iteration + 1, config.seeds, rollouts.s,
                                  min(trainer.task.dim, 3))
            if primary and (interrupt.requested or stopping or iteration + 1 == config.iterations
                            or (iteration + 1) % config.checkpoint_every == 0):
                writer.wait()  # metrics before the checkpoint: a kill in between leaves records resume drops
                trainer.checkpointer.save(iteration + 1, state, trainer.meta(
                    state, population, np.asarray(rollouts.total_return).reshape(trainer.num_seeds, -1)))
                saved = iteration + 1
            log(progress_line(trainer.task.name, records, config.iterations))
            if interrupt.requested:
                log(f"interrupted after iteration {iteration + 1}: checkpoint saved; continue with "
                    f"resume={run_dir}")
                return None
            if stopping:
                log(f"stopping after iteration {iteration + 1}: at least {config.stop_successes} of "
                    f"{config.num_samples} rollouts succeeded and the return has plateaued (stop_successes)")
                break
    if not primary:
        return None
    deploy = deploy_params(config, state)
    simulation = trainer.engine if isinstance(trainer.engine, RolloutFn) else None
    return artifacts.finish(run_dir, config, trainer.task, deploy, wall_s=time.perf_counter() - started,
                            certificate=trainer.meta(state).get("certificate"),
                            engine=trainer.engine if simulation is None else None, reuse=simulation,
                            metrics_by_seed=_by_seed(config.seeds, history))


def _write_records(metrics_file: Any, records: list[dict[str, Any]]) -> None:
    """Appends an iteration's records to metrics.jsonl, one JSON line per seed, and flushes."""
    metrics_file.writelines(json.dumps(record) + "\n" for record in records)
    metrics_file.flush()


def _write_exploration(run_dir: Path, iteration: int, seeds: tuple[int, ...], paths: jax.Array, axes: int) -> None:
    """Adds iteration `iteration`'s paths (`Rollouts.s`, (num_seeds * N_s, T', D)) to exploration.npz.

    Their first `axes` coordinates, per seed.
    """
    per_seed = np.asarray(paths)[..., :axes].reshape(len(seeds), -1, paths.shape[1], axes)
    artifacts.add_exploration(run_dir, iteration, dict(zip(seeds, per_seed, strict=True)))


def _by_seed(seeds: tuple[int, ...], history: list[list[dict[str, Any]]]) -> dict[int, list[dict[str, Any]]]:
    """The records of `history` (one list of per-seed records per iteration) by seed, as `read_metrics`."""
    return {seed: [records[index] for records in history] for index, seed in enumerate(seeds)}


def _records_by_iteration(metrics_path: Path) -> list[list[dict[str, Any]]]:
    """The records already in metrics.jsonl (a resumed run), grouped per iteration."""
    by_iteration: dict[int, list[dict[str, Any]]] = {}
    for line in metrics_path.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            by_iteration.setdefault(record["iteration"], []).append(record)
    return [by_iteration[key] for key in sorted(by_iteration)]
