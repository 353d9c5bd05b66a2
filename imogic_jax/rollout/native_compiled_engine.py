"""The native engine (`backend=native`): a whole rollout on MuJoCo's C physics as one XLA program.

The per-step loop (`native_engine.NativeLoopRollout`) returns to Python at every control step:
a jitted call for the control step, then the physics through `mujoco.batch`. On a 2-core CPU
that call costs 120-250 us of XLA's runtime around 10 us of arithmetic, and the step's
arithmetic in one compiled scan costs 10 us (BENCHMARKS.md). This engine compiles the rollout
as one `lax.scan` over the control steps whose body computes the readings and the control step
in JAX and advances the physics through the kernel's XLA FFI handler (`native_kernel`), which
steps a MuJoCo batch (mjbatch.h) on MuJoCo's thread pool and writes the fields of the new state
back into the program. The physics and its divergence criterion are the loop's, call for call
(float64, the alive simulations stepped by `num_substeps` physics steps and the forward stages
to mjSTAGE_VEL, a simulation whose call failed or whose warning counters rose no longer
stepped), and so is the control step, group by group. Each group's step is fenced by
optimisation barriers, so that XLA compiles it alone whatever surrounds it: without them it
fused the step with the scan's bookkeeping when the batch was one group and not when it was
several, and a search's energy records differed in float32's last bits alone and among others.
With them the engine gives the loop's numbers bit for bit in the tests (tests/rollout/
test_engines.py; a full paper-scale block Task 2 training's metrics.jsonl is the loop's,
BENCHMARKS.md), though that is XLA's behaviour, not a promise of the design.

The batch is not split over JAX's devices (`sharding=always` is refused): MuJoCo's thread pool
already spreads the physics over every core, and the control step costs little beside it. On a
machine whose default JAX device is a GPU the program runs on JAX's CPU device (the kernel's
handlers are CPU handlers) and its results move to the default device; there the per-step loop,
whose control step runs on the GPU, measured faster (2.7x at 16384 block rollouts, BENCHMARKS.md).
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax

from imogic_jax import program_cache
from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.native_engine import by_group, first_carry, guarded_step
from imogic_jax.rollout.native_kernel import READ_TARGET, STEP_TARGET, Kernel
from imogic_jax.rollout.packing import Packing
from imogic_jax.rollout.readings import FIELDS, FieldReader
from imogic_jax.rollout.step import Layer
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks.base import Task


class NativeRollout:
    """Rollouts of `task` for a fixed batch size, each one compiled program; call with validated inputs.

    `group_size` (rollouts per search, dividing the batch): as for `NativeLoopRollout`, the
    control step runs group by group through one program of `group_size` rows, so that a
    search's numbers do not depend on the number of searches in the batch.

    Holds its MuJoCo batch between calls (each call resets it) and returns when the rollout is
    done, so one instance must not be called from several threads at once.
    """

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int, layer: Layer,
                 group_size: int | None = None):
        group_size = num_rollouts if group_size is None else group_size
        if num_rollouts % group_size:
            raise ValueError(f"group_size {group_size} does not divide num_rollouts {num_rollouts}")
        self.num_rollouts = num_rollouts
        dtype = jnp.zeros(()).dtype  # JAX's default float
        data = mujoco.MjData(task.model)
        # The kernel writes the fields side by side in this packing's order (its leaves' order).
        packing = Packing({name: jax.ShapeDtypeStruct((1, *np.shape(getattr(data, name))), dtype) for name in FIELDS},
                          num_leading=1, dtype=dtype)
        in_order = list(packing.unpack(np.zeros((1, packing.size))))
        self._kernel = Kernel(task.model, nsim=num_rollouts, nstep=task.timing.num_substeps, fields=in_order)
        assert packing.size == self._kernel.size, (packing.size, self._kernel.size)
        read = FieldReader(task.model, task.site_id, task.body_id)
        guarded = guarded_step(task, layer, horizon)
        written = (jax.ShapeDtypeStruct((num_rollouts, self._kernel.size), dtype),  # the fields, side by side
                   jax.ShapeDtypeStruct((num_rollouts,), bool))  # which simulations still run
        read_fields = jax.ffi.ffi_call(READ_TARGET, written, has_side_effect=True)
        step_physics = jax.ffi.ffi_call(STEP_TARGET, written, has_side_effect=True)

        def readings_of(fields):  # (rows, size) -> Readings with leading (rows,)
            return read(packing.unpack(fields), jnp)

        def one_group(group, t):  # fenced: compiled alone, the same code for one group or several
            params, fields, alive, wrench, tank = lax.optimization_barrier(group)
            return lax.optimization_barrier(guarded(params, readings_of(fields), alive, wrench, tank, t))

        def rollout(params: IMogicParams, address: jax.Array) -> Rollouts:
            fields, alive = read_fields(address)  # at the start state, which `Kernel.reset` set

            def control_step(carry, t):
                fields, alive, wrench, tank = carry
                ctrl, wrench, tank, record = by_group(functools.partial(one_group, t=t),
                                                      (params, fields, alive, wrench, tank), group_size)
                fields, alive = lax.cond(t < horizon, lambda: step_physics(address, ctrl, alive),
                                         lambda: (fields, alive))  # the state after the last: no step
                return (fields, alive, wrench, tank), record

            start = (fields, alive, *first_carry(task, readings_of(fields)))
            _, records = lax.scan(control_step, start, jnp.arange(horizon + 1))  # leaves (T + 1, B, ...)
            return summarize_records(jax.tree.map(lambda leaf: jnp.moveaxis(leaf, 0, 1), records),
                                     decimation=decimation)

        self._cpu = jax.local_devices(backend="cpu")[0]  # the kernel's handlers are the CPU's (this process's)
        self._default = jax.local_devices()[0]  # where the results go
        if jax.default_backend() == "cpu":  # kept between processes: a warm run traces nothing
            built_from = program_cache.class_fingerprint(type(task)) + program_cache.fingerprint(
                vars(task), layer, num_rollouts, horizon, decimation, group_size)
            self._rollout = program_cache.cached_program(rollout, name="native.rollout", closure=built_from,
                                                         custom_calls=(READ_TARGET, STEP_TARGET))
        else:  # (a saved program is lowered for the default platform)
            self._rollout = jax.jit(rollout)

    def __call__(self, params: IMogicParams, initial_qpos: np.ndarray) -> Rollouts:
        """Rolls out `params` (JAX's default float) from `initial_qpos` (num_rollouts, nq)."""
        self._kernel.reset(initial_qpos)
        # On the CPU, and done before returning: the next call resets the batch this one steps.
        rollouts = jax.block_until_ready(self._rollout(*jax.device_put((params, self._kernel.address), self._cpu)))
        return rollouts if self._default == self._cpu else jax.device_put(rollouts, self._default)
