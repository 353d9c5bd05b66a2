"""Choosing a rollout engine, and checking what enters it."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.mjx_engine import MjxRollout
from imogic_jax.rollout.native_engine import NativeRollout
from imogic_jax.rollout.summary import Rollouts
from imogic_jax.tasks.base import Task

BACKENDS = ("auto", "mjx", "native")


def resolve_backend(backend: str) -> str:
    """`auto` is `native` when JAX runs on the CPU and `mjx` on an accelerator.

    On the CPU the C engine is much faster than MJX: on the 2-core development machine, for
    block Task 1 with contact-rich policies, 8e4 against 5e3 physics steps/s for 15 rollouts
    and 2.4e5 against 4e3 for 128 (REFERENCE.md, section 5, has earlier figures). MJX pays off
    on an accelerator with many rollouts at once.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown rollout backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        return "native" if jax.default_backend() == "cpu" else "mjx"
    return backend


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _param_shapes(leading: tuple[int, ...], num_components: int, dim: int) -> IMogicParams:
    k, d = num_components, dim
    return IMogicParams(
        base_stiffness=(*leading, d, d),
        base_damping=(*leading, d, d),
        stiffness=(*leading, k, d, d),
        damping=(*leading, k, d, d),
        attractors=(*leading, k, d),
        sharpness=(*leading, k),
    )


def check_params(params: IMogicParams, *, dim: int, leading: tuple[int, ...], axes: str) -> None:
    """Raises ValueError unless every leaf has the shape IMogicParams needs for D = `dim`.

    `leading` is the shape of the batch axes in front (named `axes` in the message); K is read
    from `sharpness` and may be any K >= 0, the same for every leaf.
    """
    if not isinstance(params, IMogicParams):
        raise TypeError(f"params must be an IMogicParams, got {type(params).__name__}")
    sharpness = np.shape(params.sharpness)
    if len(sharpness) != len(leading) + 1:
        raise ValueError(f"params.sharpness has shape {sharpness}; expected ({axes}, K)")
    expected = _param_shapes(leading, sharpness[-1], dim)
    wrong = [
        f"params.{name} has shape {np.shape(leaf)}, expected {shape}"
        for name, leaf, shape in zip(IMogicParams._fields, params, expected, strict=True)
        if tuple(np.shape(leaf)) != shape
    ]
    if wrong:
        raise ValueError(
            "; ".join(wrong)
            + f" (leading axes ({axes}) = {leading}, D = task.dim = {dim}, "
            f"K = {sharpness[-1]} from params.sharpness)"
        )


def check_initial_qpos(task: Task, initial_qpos, *, num: int, axis: str) -> np.ndarray:
    """The start configurations as a (num, nq) float64 array, or ValueError saying why not."""
    qpos = np.asarray(initial_qpos, dtype=np.float64)
    expected = (num, task.model.nq)
    if qpos.shape != expected:
        raise ValueError(
            f"initial_qpos has shape {qpos.shape}; expected ({axis}, nq) = {expected} "
            f"for task {task.name!r}"
        )
    try:
        task.validate_initial_qpos(qpos)
    except ValueError as error:
        raise ValueError(f"initial_qpos rejected by task {task.name!r}: {error}") from error
    return qpos


class RolloutFn:
    """A built rollout, `(params, initial_qpos) -> Rollouts`: checks its inputs, then runs its
    engine (`MjxRollout` or `NativeRollout`) on them."""

    def __init__(self, task: Task, engine: MjxRollout | NativeRollout, backend: str):
        self.task = task
        self.engine = engine
        self.backend = backend
        self.num_rollouts = engine.num_rollouts

    def __call__(self, params: IMogicParams, initial_qpos) -> Rollouts:
        check_params(params, dim=self.task.dim, leading=(self.num_rollouts,), axes="num_rollouts")
        qpos = check_initial_qpos(
            self.task, initial_qpos, num=self.num_rollouts, axis="num_rollouts"
        )
        return self.engine(params, qpos)


def make_rollout(
    task: Task,
    *,
    backend: str = "auto",
    num_rollouts: int,
    decimation: int = 1,
    horizon: int | None = None,
) -> RolloutFn:
    """Builds the rollout function of `task` for a fixed batch size, once per configuration.

    The returned function maps `params` (IMogicParams whose leaves lead with (num_rollouts,):
    (num_rollouts, D, D), (num_rollouts, K, D, D), (num_rollouts, K, D), (num_rollouts, K))
    and `initial_qpos` (num_rollouts, nq) to `Rollouts` with leading axis num_rollouts. Every
    rollout starts at rest (qvel = 0) at its initial_qpos and runs `horizon` control steps of
    the task's timing. Engines keep their compiled functions (and the native engine its
    `mujoco.batch.Batch`), and calls with the same configuration return the same cached
    function, so a training loop compiles once per K.

    Args:
      task: the task (hashed by identity).
      backend: "mjx" (jitted MJX, float32 by default, CPU or accelerator), "native" (MuJoCo C
        on a `mujoco.batch.Batch`, float64 physics, CPU) or "auto" (see `resolve_backend`).
      num_rollouts: B, the batch size.
      decimation: keep every `decimation`-th state of the qpos, s and sd trajectories.
      horizon: number of control steps T; by default `task.timing.horizon`.
    """
    return _build(
        task,
        resolve_backend(backend),
        _positive_int("num_rollouts", num_rollouts),
        _positive_int("decimation", decimation),
        _positive_int("horizon", task.timing.horizon if horizon is None else horizon),
    )


@functools.lru_cache(maxsize=32)
def _build(task: Task, backend: str, num_rollouts: int, decimation: int, horizon: int):
    engine_type = MjxRollout if backend == "mjx" else NativeRollout
    engine = engine_type(task, num_rollouts=num_rollouts, horizon=horizon, decimation=decimation)
    return RolloutFn(task, engine, backend)


def _repeat(leaf, repeats: int):
    # NumPy input stays NumPy (float64 for the native engine); device arrays stay on device.
    xp = np if isinstance(leaf, np.ndarray) else jnp
    return xp.repeat(leaf, repeats, axis=0)


def rollout(
    task: Task,
    params: IMogicParams,
    initial_qpos,
    *,
    backend: str = "auto",
    decimation: int = 1,
    horizon: int | None = None,
) -> Rollouts:
    """Every parameter set of a population from every initial state, as one flat batch.

    Args:
      task: the task.
      params: P parameter sets, leaves (P, D, D), (P, K, D, D), (P, K, D), (P, K).
      initial_qpos: (E, nq) start configurations.
      backend, decimation, horizon: as for `make_rollout`.

    Returns:
      Rollouts with leading axis P * E, population-major: index p * E + e is parameter set p
      from initial state e (`.reshape(P, E, ...)` recovers the two axes).
    """
    if not isinstance(params, IMogicParams):
        raise TypeError(f"params must be an IMogicParams, got {type(params).__name__}")
    population = np.shape(params.sharpness)[:1]
    check_params(params, dim=task.dim, leading=population, axes="P")
    qpos = np.asarray(initial_qpos, dtype=np.float64)
    if qpos.ndim != 2:
        raise ValueError(f"initial_qpos has shape {qpos.shape}; expected (E, nq)")
    (num_params,), num_states = population, qpos.shape[0]
    fn = make_rollout(
        task,
        backend=backend,
        num_rollouts=num_params * num_states,
        decimation=decimation,
        horizon=horizon,
    )
    flat_params = jax.tree.map(lambda leaf: _repeat(leaf, num_states), params)
    return fn(flat_params, np.tile(qpos, (num_params, 1)))
