"""The native engine: MuJoCo's C physics on a long-lived `mujoco.batch.Batch`.

Per control step: read `Readings` of every simulation (`BatchReader`), evaluate the shared
`control_step` on the whole batch in one jitted `vmap`, write the controls and advance every
healthy simulation by `num_substeps` physics steps with `stage=mjSTAGE_VEL` (which leaves the
readings of the new state current). Physics runs in float64; the policy and task code in JAX's
default precision (float32 unless x64 is enabled), as in MJX. Scoping x64 to this engine with
`jax.enable_x64` is unsafe: with jax 0.12.1, after a trace under it, a later float32 trace that
closes over a NumPy float64 constant (a task's goal) failed to lower.

Divergence. MuJoCo's C engine does not let a simulation go NaN: when positions, velocities or
accelerations become non-finite or exceed mjMAXVAL it warns and resets the simulation to qpos0
(mjWARN_BADQPOS / BADQVEL / BADQACC), and it zeroes controls that are bad (mjWARN_BADCTRL).
Such a simulation would continue from the reset state, a silently wrong trajectory. The Batch
exposes each simulation's warning counters (`batch.warning`, (nsim, mjNWARNING, 2), column 1
the count), and raises `mujoco.batch.SimulationError` (with the failing `ids`) when MuJoCo
raised an error in some simulations, which then keep their pre-call state. A simulation whose
warning counters rose during a control step, or that raised, is diverged from the state that
step led to on: it is no longer stepped and its records are marked unhealthy, so `summarize_records`
flags it. This is the criterion `Batch.rollout` itself applies ("a simulation whose warning
counters rise stops stepping").
"""

import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import numpy as np

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.readings import BatchReader
from imogic_jax.rollout.step import Layer, StepRecord, batched_control_step, initial_tank
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks.base import Task

_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL


class NativeRollout:
    """Rollouts of `task` for a fixed batch size on `mujoco.batch`; call with validated inputs.

    Holds its Batch between calls (each call resets it), so one instance must not be called
    from several threads at once.
    """

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int, layer: Layer):
        self.num_rollouts = num_rollouts
        self._horizon = horizon
        self._num_substeps = task.timing.num_substeps
        self._dim = task.dim
        self._batch = mujoco.batch.Batch(task.model, nsim=num_rollouts, nthread=os.cpu_count())
        self._reader = BatchReader(task.model, self._batch, task.site_id, task.body_id)
        self._qpos = self._batch.bind("qpos")
        self._ctrl = self._batch.bind("ctrl")
        batched_step = functools.partial(batched_control_step, task, layer)
        batched_tank = jax.vmap(functools.partial(initial_tank, task))

        def step(params, readings, previous_wrench, tank, alive, t, records: StepRecord):
            # The records of all states live in (B, T + 1, ...) buffers, donated and updated in
            # place, so that the host loop neither keeps nor stacks per-step arrays.
            ctrl, wrench, tank, record = batched_step(params, readings, previous_wrench, tank, t == 0, t == horizon)
            record = record._replace(healthy=record.healthy & alive)
            records = jax.tree.map(lambda all_, one: all_.at[:, t].set(one), records, record)
            return ctrl, wrench, tank, records

        def empty_state(params, readings):
            tank = batched_tank(readings)
            record = jax.eval_shape(
                batched_step, params, readings, jnp.zeros((num_rollouts, task.dim)), tank, True, True
            )[3]
            records = jax.tree.map(
                lambda leaf: jnp.zeros((num_rollouts, horizon + 1, *leaf.shape[1:]), leaf.dtype),
                record,
            )
            return tank, records

        self.compiled_step = jax.jit(step, donate_argnums=6)
        self._empty_state = jax.jit(empty_state)
        self.compiled_summary = jax.jit(functools.partial(summarize_records, decimation=decimation))

    def _advance(self, alive: np.ndarray, warnings: np.ndarray) -> np.ndarray:
        """Steps the alive simulations one control step; returns which are still alive."""
        ids = None if alive.all() else np.flatnonzero(alive)
        failed = np.zeros_like(alive)
        try:
            self._batch.step(ids=ids, nstep=self._num_substeps, stage=_STAGE_VEL)
        except mujoco.batch.SimulationError as error:
            failed[error.ids] = True
        warned = np.any(self._batch.warning[:, :, 1] != warnings, axis=1)
        return alive & ~warned & ~failed

    def __call__(self, params: IMogicParams, initial_qpos: np.ndarray) -> Rollouts:
        """Rolls out `params` (JAX's default float) from `initial_qpos` (num_rollouts, nq)."""
        batch = self._batch
        dtype = params.base_stiffness.dtype
        batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:] = initial_qpos
        batch.forward(stage=_STAGE_VEL)
        warnings = batch.warning[:, :, 1].copy()  # (nsim, mjNWARNING) counts since the reset
        alive = np.ones(self.num_rollouts, bool)
        readings = self._reader()
        tank, records = self._empty_state(params, readings)
        wrench = jnp.zeros((self.num_rollouts, self._dim), dtype)
        for t in range(self._horizon + 1):
            ctrl, wrench, tank, records = self.compiled_step(
                params, readings, wrench, tank, alive, np.int32(t), records
            )
            if t < self._horizon:
                # A diverged simulation is no longer stepped; its controls do not matter.
                self._ctrl[:] = np.where(alive[:, None], np.asarray(ctrl), 0.0)
                alive = self._advance(alive, warnings)
                readings = self._reader()
        return self.compiled_summary(records)
