"""Choosing a rollout engine, and checking what enters it."""

import functools
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.backends import resolve_backend
from imogic_jax.rollout.devices import batch_mesh, check_sharding, padded_size
from imogic_jax.rollout.step import DEFAULT_LAYER, Layer
from imogic_jax.rollout.summary import Rollouts
from imogic_jax.tasks.base import Task


class Engine(Protocol):
    """What `MjxRollout`, `NativeRollout`, `NativeLoopRollout` and `WarpRollout` are to `RolloutFn`."""

    num_rollouts: int

    def __call__(self, params: IMogicParams, initial_qpos: Any) -> Rollouts:
        """Rolls out validated inputs."""
        ...


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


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
    expected = IMogicParams.shapes(sharpness[-1], dim, leading)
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
    """A built rollout, `(params, initial_qpos) -> Rollouts`.

    It checks its inputs, then runs its engine (`MjxRollout`, `NativeRollout`, `NativeLoopRollout` or
    `WarpRollout`) on them.
    """

    def __init__(self, task: Task, engine: Engine, num_rollouts: int | None = None, group_size: int = 1):
        self.task = task
        self.engine = engine
        # The engine may run more rollouts than asked for (padding to divide over the devices):
        # copies of the first `group_size` rows, whose results are dropped.
        self.num_rollouts = engine.num_rollouts if num_rollouts is None else num_rollouts
        # Rows computed by one compiled program (the native engine's search groups; else 1).
        self.group_size = group_size
        self._padding = np.arange(engine.num_rollouts - self.num_rollouts) % group_size

    def __call__(self, params: IMogicParams, initial_qpos) -> Rollouts:
        """Rolls out `params` (leaves (num_rollouts, ...)) from `initial_qpos` (num_rollouts, nq)."""
        check_params(params, dim=self.task.dim, leading=(self.num_rollouts,), axes="num_rollouts")
        qpos = check_initial_qpos(
            self.task, initial_qpos, num=self.num_rollouts, axis="num_rollouts"
        )
        dtype = jnp.zeros(()).dtype  # JAX's default float: float32 unless x64 is on
        params = jax.tree.map(lambda leaf: jnp.asarray(leaf, dtype), params)
        if not self._padding.size:
            return self.engine(params, qpos)
        params = jax.tree.map(lambda leaf: jnp.concatenate([leaf, leaf[self._padding]]), params)
        rollouts = self.engine(params, np.concatenate([qpos, qpos[self._padding]]))
        return jax.tree.map(lambda leaf: leaf[:self.num_rollouts], rollouts)


def make_rollout(
    task: Task,
    *,
    backend: str = "auto",
    num_rollouts: int,
    decimation: int = 1,
    horizon: int | None = None,
    layer: Layer = DEFAULT_LAYER,
    group_size: int | None = None,
    sharding: str = "auto",
) -> RolloutFn:
    """Builds the rollout function of `task` for a fixed batch size, once per configuration.

    The returned function maps `params` (IMogicParams whose leaves lead with (num_rollouts,):
    (num_rollouts, D, D), (num_rollouts, K, D, D), (num_rollouts, K, D), (num_rollouts, K))
    and `initial_qpos` (num_rollouts, nq) to `Rollouts` with leading axis num_rollouts. Every
    rollout starts at rest (qvel = 0) at its initial_qpos and runs `horizon` control steps of
    the task's timing. Engines keep their compiled functions (and the native engines their
    MuJoCo batch), and calls with the same configuration return the same cached function, so a
    training loop compiles once per K.

    Args:
      task: the task (hashed by identity).
      backend: "mjx" (jitted MJX, float32 by default, CPU or accelerator), "native" (MuJoCo C,
        float64 physics, CPU: each rollout one compiled program, the physics through a C++
        kernel built on first use), "native_loop" (the same physics on a `mujoco.batch.Batch`,
        a jitted call per control step; needs no compiler), "warp" (MJX with MuJoCo Warp's
        physics, float32, a CUDA device; needs warp-lang) or "auto" (see `resolve_backend`).
      num_rollouts: B, the batch size.
      decimation: keep every `decimation`-th state of the qpos, s and sd trajectories.
      horizon: number of control steps T; by default `task.timing.horizon`.
      layer: the passivity layer (`Layer.from_mode`): the gate on by default; `Layer(gate=False)`
        applies the policy's wrench unchanged (the paper's controller) and records its energy.
      group_size: rollouts per search (dividing num_rollouts; None: the whole batch). The native
        engines compute each group with the same compiled step, so a search's rollouts are the
        same bits whatever the number of searches in the batch; MJX and Warp vmap the batch
        whole (on a GPU a loop over searches would cost their throughput) and ignore it.
      sharding: "auto", "always" or "never" (`imogic_jax.rollout.devices`): whether the batch is
        split over this process's devices, whole groups to each on the native loop and single
        rollouts on MJX and Warp, padded with copies of the first group (or rollout) to divide.
        The native engine does not split its batch ("always" is refused; MuJoCo's thread pool
        runs its physics on every core).
    """
    num_rollouts = _positive_int("num_rollouts", num_rollouts)
    group_size = num_rollouts if group_size is None else _positive_int("group_size", group_size)
    if num_rollouts % group_size:
        raise ValueError(f"group_size must divide num_rollouts = {num_rollouts}, got {group_size}")
    return _build(
        task,
        resolve_backend(backend),
        num_rollouts,
        _positive_int("decimation", decimation),
        _positive_int("horizon", task.timing.horizon if horizon is None else horizon),
        layer,
        group_size,
        check_sharding(sharding),
    )


@functools.lru_cache(maxsize=32)
def _build(task: Task, backend: str, num_rollouts: int, decimation: int, horizon: int, layer: Layer,
           group_size: int, sharding: str):
    if backend == "native":  # one program per rollout, its physics on MuJoCo's thread pool
        if sharding == "always":
            raise ValueError("backend=native runs each rollout as one program, its physics on MuJoCo's thread pool "
                             "over every core, and does not split it over devices; sharding=always is allowed with "
                             "backend=native_loop, mjx or warp")
        from imogic_jax.rollout.native_compiled_engine import NativeRollout

        native = NativeRollout(task, num_rollouts=num_rollouts, horizon=horizon, decimation=decimation, layer=layer,
                               group_size=group_size)
        return RolloutFn(task, native, num_rollouts, group_size)
    # The unit split over devices: a search's group on the native loop (its numbers then do not
    # depend on the device count), a single rollout on MJX and Warp.
    unit = group_size if backend == "native_loop" else 1
    mesh = batch_mesh(num_rollouts // unit, f"the {backend} engine's {'groups of ' if unit > 1 else ''}rollouts",
                      sharding)
    padded = padded_size(num_rollouts // unit, mesh) * unit
    common: dict[str, Any] = {"num_rollouts": padded, "horizon": horizon, "decimation": decimation, "layer": layer,
                              "mesh": mesh}
    # Each engine's module is imported only when it is built: MJX is slow to import.
    engine: Engine
    if backend == "mjx":
        from imogic_jax.rollout.mjx_engine import MjxRollout

        engine = MjxRollout(task, **common)
    elif backend == "warp":
        from imogic_jax.rollout.warp_engine import WarpRollout

        engine = WarpRollout(task, **common)
    else:
        from imogic_jax.rollout.native_engine import NativeLoopRollout

        engine = NativeLoopRollout(task, **common, group_size=group_size)
    return RolloutFn(task, engine, num_rollouts, unit)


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
    layer: Layer = DEFAULT_LAYER,
) -> Rollouts:
    """Every parameter set of a population from every initial state, as one flat batch.

    Args:
      task: the task.
      params: P parameter sets, leaves (P, D, D), (P, K, D, D), (P, K, D), (P, K).
      initial_qpos: (E, nq) start configurations.
      backend: as for `make_rollout`.
      decimation: as for `make_rollout`.
      horizon: as for `make_rollout`.
      layer: as for `make_rollout`.

    Returns:
      Rollouts with leading axis P * E, population-major: index p * E + e is parameter set p
      from initial state e (`.reshape(P, E, ...)` recovers the two axes).
    """
    population = np.shape(getattr(params, "sharpness", ()))[:1]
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
        layer=layer,
    )
    flat_params = jax.tree.map(lambda leaf: _repeat(leaf, num_states), params)
    return fn(flat_params, np.tile(qpos, (num_params, 1)))
