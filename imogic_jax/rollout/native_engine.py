"""The native loop (`backend=native_loop`): MuJoCo's C physics, a jitted call per control step.

The physics runs on a long-lived `mujoco.batch.Batch`. This module also holds what the loop
shares with the native engine (`native_compiled_engine`, `backend=native`), which runs the same
steps as one compiled program, without Python between them.

Per control step: copy MuJoCo's fields of every simulation into one packed array (`packing`),
evaluate the readings (`readings.FieldReader`) and the shared control step on the whole batch in
one jitted call, write the controls and advance every healthy simulation by `num_substeps`
physics steps with `stage=mjSTAGE_VEL` (which leaves the fields of the new state current). The
jitted call takes and returns a handful of packed arrays (the fields, the carried wrench and
tank, the records of all states, donated and updated in place), because on a CPU each array a
call passes costs more than the small arithmetic on it. Physics runs in float64; the readings,
the policy and task code in JAX's default precision (float32 unless x64 is enabled), as in MJX.
Scoping x64 to this engine with `jax.enable_x64` is unsafe: with jax 0.12.1, after a trace
under it, a later float32 trace that closes over a NumPy float64 constant (a task's goal)
failed to lower.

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
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import mujoco.batch
import numpy as np

from imogic_jax import passivity, program_cache
from imogic_jax.arrays import Array
from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.devices import jit_split
from imogic_jax.rollout.packing import Packing
from imogic_jax.rollout.readings import FIELDS, FieldReader
from imogic_jax.rollout.step import Layer, batched_control_step, initial_tank
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks.base import Readings, Task

_STAGE_VEL = mujoco.mjtStage.mjSTAGE_VEL


def first_carry(task: Task, readings: Readings) -> tuple[Array, passivity.Tank]:
    """What the first control step is passed: a previous wrench (any value at t = 0) and a tank."""
    rows = readings.qpos.shape[0]
    return jnp.zeros((rows, task.dim), readings.qpos.dtype), jax.vmap(functools.partial(initial_tank, task))(readings)


def guarded_step(task: Task, layer: Layer, horizon: int) -> Callable:
    """`batched_control_step` of simulations that MuJoCo may have stopped (module docstring).

    The returned `step(params, readings, alive, wrench, tank, t)` marks the records of the
    simulations not `alive` unhealthy and gives them zero controls (they are no longer stepped).
    """

    def step(params, readings, alive, wrench, tank, t):
        ctrl, wrench, tank, record = batched_control_step(task, layer, params, readings, wrench, tank, t == 0,
                                                          t == horizon)
        record = record._replace(healthy=record.healthy & alive)
        return jnp.where(alive[:, None], ctrl, 0.0), wrench, tank, record

    return step


def by_group(function, batched, group_size: int):
    """`function` on consecutive groups of `group_size` rows of every leaf of `batched`, in a loop.

    Each group runs through the same compiled program of `group_size` rows, so a row's results do
    not depend on how many groups the batch holds (one group: `function` itself).
    """
    num_rows = jax.tree.leaves(batched)[0].shape[0]
    if num_rows == group_size:
        return function(batched)
    grouped = jax.tree.map(lambda leaf: leaf.reshape(num_rows // group_size, group_size, *leaf.shape[1:]), batched)
    return jax.tree.map(lambda leaf: leaf.reshape(num_rows, *leaf.shape[2:]), jax.lax.map(function, grouped))


class NativeLoopRollout:
    """Rollouts of `task` for a fixed batch size on `mujoco.batch`; call with validated inputs.

    `group_size` (rollouts per search, dividing the batch): the control step runs group by group
    through one compiled program, so that a search's numbers are the same bits whatever the number
    of searches in the batch (XLA's CPU code for a fused step depends on the batch size, and a
    last-bit difference grows over a training run). On this CPU the loop over groups costs no more
    than one step over the whole batch (BENCHMARKS.md). None: the whole batch is one group.
    `mesh` (`devices.batch_mesh`, dividing the groups): the jitted step split over its devices,
    whole groups to each, each device running the same per-group program (so the numbers do not
    depend on the device count either); None: one program.

    Holds its Batch between calls (each call resets it), so one instance must not be called
    from several threads at once.
    """

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int, layer: Layer,
                 group_size: int | None = None, mesh: jax.sharding.Mesh | None = None):
        group_size = num_rollouts if group_size is None else group_size
        if num_rollouts % group_size:
            raise ValueError(f"group_size {group_size} does not divide num_rollouts {num_rollouts}")
        self.num_rollouts = num_rollouts
        self._horizon = horizon
        self._num_substeps = task.timing.num_substeps
        self._batch = mujoco.batch.Batch(task.model, nsim=num_rollouts, nthread=os.cpu_count())
        # Bound before the Batch's first call: a derived field bound later reads zero until the next.
        self._fields = {name: self._batch.bind(name) for name in FIELDS}
        self._qpos = self._batch.bind("qpos")
        self._ctrl = self._batch.bind("ctrl")
        dtype = jnp.zeros(()).dtype  # JAX's default float
        read = FieldReader(task.model, task.site_id, task.body_id)
        guarded = guarded_step(task, layer, horizon)
        # The packed layouts, from the shapes of one call: what enters from MuJoCo (its fields
        # and which simulations still run), what a step carries to the next, and its record.
        inputs = {"fields": {name: jax.ShapeDtypeStruct(field.shape, dtype) for name, field in self._fields.items()},
                  "alive": jax.ShapeDtypeStruct((num_rollouts,), bool)}
        self._inputs = Packing(inputs, num_leading=1, dtype=dtype)

        def readings_of(packed_inputs):
            unpacked = self._inputs.unpack(packed_inputs)
            return read(unpacked["fields"], jnp), unpacked["alive"]

        def start_carry(packed_inputs):
            return first_carry(task, readings_of(packed_inputs)[0])

        def layouts(params) -> tuple[Packing, Packing]:
            # The packings of the carried state and of one step's record (a trace of the step).
            packed_inputs = jax.ShapeDtypeStruct((params.sharpness.shape[0], self._inputs.size), dtype)
            carry = jax.eval_shape(start_carry, packed_inputs)

            def record_of(params, packed_inputs):
                wrench, tank = start_carry(packed_inputs)
                readings, alive = readings_of(packed_inputs)
                return guarded(params, readings, alive, wrench, tank, jnp.int32(0))[3]

            record = jax.eval_shape(record_of, params, packed_inputs)
            return Packing(carry, num_leading=1, dtype=dtype), Packing(record, num_leading=1, dtype=dtype)

        def step(params, packed_inputs, packed_carry, packed_records, t):
            carry_packing, record_packing = self._layouts(params)

            def one_group(group):
                group_params, group_inputs, group_carry = group
                readings, alive = readings_of(group_inputs)
                ctrl, wrench, tank, record = guarded(group_params, readings, alive,
                                                     *carry_packing.unpack(group_carry), t)
                return ctrl, carry_packing.pack((wrench, tank)), record_packing.pack(record)

            ctrl, packed_carry, packed_record = by_group(one_group, (params, packed_inputs, packed_carry), group_size)
            packed_records = jax.lax.dynamic_update_index_in_dim(packed_records, packed_record, t, axis=1)
            return ctrl, packed_carry, packed_records

        def start(params, packed_inputs):
            # The packed carry at the start state, and the records of all states (B, T + 1, n).
            carry_packing, record_packing = self._layouts(params)
            records = jnp.zeros((num_rollouts, horizon + 1, record_packing.size), dtype)
            return carry_packing.pack(start_carry(packed_inputs)), records

        def summary(params, packed_records):
            _, record_packing = self._layouts(params)
            return summarize_records(record_packing.unpack(packed_records), decimation=decimation)

        self._build_layouts = layouts
        self._packings: dict[tuple[int, ...], tuple[Packing, Packing]] = {}
        if mesh is None:  # the programs are kept between processes: a warm run traces none of them
            built_from = program_cache.class_fingerprint(type(task)) + program_cache.fingerprint(
                vars(task), layer, num_rollouts, horizon, decimation, group_size)
            self._compiled_step = program_cache.cached_program(step, name="native.step", closure=built_from,
                                                               donate_argnums=(2, 3))
            self._start = program_cache.cached_program(start, name="native.start", closure=built_from)
            self._summary = program_cache.cached_program(summary, name="native.summary", closure=built_from)
        else:
            self._compiled_step = jit_split(step, mesh, num_split=4, num_replicated=1, donate_argnums=(2, 3))
            self._start = jax.jit(start)
            self._summary = jax.jit(summary)

    def _layouts(self, params: IMogicParams) -> tuple[Packing, Packing]:
        """The packings of the carried state and of a record for parameters of this K, built once per K."""
        key = params.sharpness.shape
        if key not in self._packings:
            self._packings[key] = self._build_layouts(params)
        return self._packings[key]

    def _read(self, alive: np.ndarray) -> np.ndarray:
        """The packed inputs of a step: MuJoCo's fields at the current state and `alive`."""
        return self._inputs.pack({"fields": {name: field for name, field in self._fields.items()},
                                  "alive": alive}, np)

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
        batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:] = initial_qpos
        batch.forward(stage=_STAGE_VEL)
        warnings = batch.warning[:, :, 1].copy()  # (nsim, mjNWARNING) counts since the reset
        alive = np.ones(self.num_rollouts, bool)
        inputs = self._read(alive)
        carry, records = self._start(params, inputs)
        for t in range(self._horizon + 1):
            ctrl, carry, records = self._compiled_step(params, inputs, carry, records, np.int32(t))
            if t < self._horizon:
                self._ctrl[:] = np.asarray(ctrl)
                alive = self._advance(alive, warnings)
                inputs = self._read(alive)
        return self._summary(params, records)
