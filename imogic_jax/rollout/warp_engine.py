"""The MuJoCo Warp engine: the MJX program with MuJoCo Warp's physics (`impl="warp"`).

One jitted `lax.scan` over control steps carries the whole batch: per step it reads
`Readings` from the fields MuJoCo Warp's `forward` fills (`readings.FieldReader`, the same
formulas the native engine applies to its C fields), evaluates the shared
`batched_control_step`, and advances every simulation by `num_substeps` calls of `mjx.step`
under `vmap` (one Warp launch over all worlds), followed by one `forward` that makes the fields
current at the new state (MuJoCo's step computes them before it integrates). That forward runs
with contacts and constraints disabled: the readings (kinematics, Jacobians, inertia, bias and
passive forces) do not depend on them, and the next step computes both again from the state
(its solver's warm start, `qacc_warmstart`, is written by the integrator, not by a forward), so
the rollouts are those of the full forward without its collision detection and solve. Runs in
float32 on a CUDA device, or on the CPU through Warp's CPU kernels (slow; for tests).

Warp allocates contacts for all worlds together and constraint rows per world: the task's
`warp_capacity` gives both per world. The counts are checked after every physics step; a
rollout that needs more than was allocated raises `WarpCapacityError` naming the count it
reached, never returns physics with contacts dropped.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from jax import lax

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.devices import jit_split
from imogic_jax.rollout.mjx_engine import mjx, solver_model
from imogic_jax.rollout.readings import FIELDS, FieldReader
from imogic_jax.rollout.step import Layer, batched_control_step, initial_tank
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks.base import Task

# The forward that makes the fields current for the readings skips collision and the solve.
_NO_CONTACTS_OR_CONSTRAINTS = int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)


class WarpCapacityError(RuntimeError):
    """A rollout needed more contacts or constraint rows than its engine allocated."""


def warp_available() -> str | None:
    """None when MuJoCo Warp can run here, else why not (for errors and skipped rows)."""
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        return "MuJoCo Warp needs the warp-lang package (pip install imogic_jax[warp])"
    return None


class _Usage(NamedTuple):
    contacts: jax.Array  # (B,)  the most contacts of the world's device at any step (one count for all its worlds)
    rows: jax.Array  # (B,)      the most constraint rows of the world at any step


def _fields(data: mjx.Data) -> dict[str, jax.Array]:
    return {name: getattr(data._impl, name) if name == "M" else getattr(data, name) for name in FIELDS}


class WarpRollout:
    """Rollouts of `task` for a fixed batch size on MuJoCo Warp; call with validated inputs.

    `mesh` (`devices.batch_mesh`, dividing the batch): each of its devices simulates its share of
    the worlds, with its own contact allocation; None: one program on the default device.
    """

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int, layer: Layer,
                 mesh: jax.sharding.Mesh | None = None):
        reason = warp_available()
        if reason is not None:
            raise RuntimeError(f"backend=warp is not available: {reason}")
        self.num_rollouts = num_rollouts
        worlds = num_rollouts if mesh is None else num_rollouts // mesh.size  # per device
        contacts, rows = task.warp_capacity["contacts"], task.warp_capacity["rows"]
        self._capacity = (worlds * contacts, rows)
        mj_model = solver_model(task.model, task.mjx_solver)
        model = mjx.put_model(mj_model, impl="warp")
        # Warp prints a warning from its kernels whenever a solver iteration cap is reached; the
        # task's capped solver reaches it by design. Capacity overflows still warn (and raise below).
        from mujoco.mjx.third_party.mujoco_warp import OverflowType

        quiet = OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        model = model.tree_replace({"opt._impl.warn_overflow": int(quiet)})
        smooth = model.tree_replace({"opt.disableflags": int(model.opt.disableflags) | _NO_CONTACTS_OR_CONSTRAINTS})
        template = mjx.make_data(mj_model, impl="warp", naconmax=worlds * contacts, njmax=rows)
        num_substeps = task.timing.num_substeps
        read = FieldReader(task.model, task.site_id, task.body_id)
        step = jax.vmap(mjx.step, in_axes=(None, 0))
        forward = jax.vmap(mjx.forward, in_axes=(None, 0))

        def usage(data: mjx.Data) -> _Usage:
            """The contacts and rows of the step that made `data` (its forward's)."""
            rows = data._impl.nefc.reshape(-1)
            return _Usage(jnp.broadcast_to(jnp.max(data._impl.nacon), rows.shape), rows)

        def physics(data: mjx.Data, most: _Usage) -> tuple[mjx.Data, _Usage]:
            def substep(_, carry):
                data, most = carry
                data = step(model, data)
                return data, _Usage(*(jnp.maximum(a, b) for a, b in zip(most, usage(data), strict=True)))

            data, most = lax.fori_loop(0, num_substeps, substep, (data, most))
            return forward(smooth, data), most

        def batch(params: IMogicParams, initial_qpos: jax.Array) -> tuple[Rollouts, _Usage]:
            start = forward(smooth, jax.vmap(lambda q: template.replace(qpos=q))(initial_qpos))

            def control(carry, step_flags):
                data, previous_wrench, tank, alive, most = carry
                is_first, is_final = step_flags
                readings = read(_fields(data), jnp)
                ctrl, wrench, tank, record = batched_control_step(
                    task, layer, params, readings, previous_wrench, tank, is_first, is_final,
                    skip_unneeded_fallback=False)  # (no branch on a GPU: see the final physics below)
                alive = alive & record.healthy
                record = record._replace(healthy=alive)
                # As in the MJX engine, a diverged world restarts from its finite start state
                # (its records stay unhealthy), so that NaNs do not hold the solver at its
                # iteration limit for the whole batch.
                data = jax.vmap(lambda d, s, a: d.where(~a, s))(data, start, alive)
                data = data.replace(ctrl=jnp.where(alive[:, None], ctrl, 0.0).astype(data.ctrl.dtype))
                # The final state's physics runs too, and its state and counts are dropped: a
                # branch on `is_final` would be a conditional, whose predicate a GPU reads back
                # to the host at every control step, idling the device while the host catches up.
                data, stepped = physics(data, most)
                most = jax.tree.map(lambda kept, new: jnp.where(is_final, kept, new), most, stepped)
                return (data, wrench, tank, alive, most), record

            readings = read(_fields(start), jnp)
            tank = jax.vmap(lambda r: initial_tank(task, r))(readings)
            wrench = jnp.zeros((initial_qpos.shape[0], task.dim), initial_qpos.dtype)
            alive = jnp.ones(initial_qpos.shape[0], bool)
            steps = jnp.arange(horizon + 1)
            carry = (start, wrench, tank, alive, usage(start))  # (zeros: no contacts yet)
            (*_, most), records = lax.scan(control, carry, (steps == 0, steps == horizon))
            records = jax.tree.map(lambda leaf: jnp.swapaxes(leaf, 0, 1), records)  # (B, T + 1, ...)
            return summarize_records(records, decimation=decimation), most

        self.compiled = jit_split(batch, mesh, num_split=2)

    def __call__(self, params: IMogicParams, initial_qpos) -> Rollouts:
        """Rolls out `params` (float32) from `initial_qpos` (num_rollouts, nq).

        Raises:
            WarpCapacityError: some step needed more contacts or constraint rows than allocated.
        """
        rollouts, most = self.compiled(params, jnp.asarray(initial_qpos, params.base_stiffness.dtype))
        contacts, rows = int(jnp.max(most.contacts)), int(jnp.max(most.rows))
        if contacts >= self._capacity[0] or rows >= self._capacity[1]:
            raise WarpCapacityError(
                f"MuJoCo Warp reached its allocation: {contacts} contacts of {self._capacity[0]} for the "
                f"worlds of a device, {rows} constraint rows of {self._capacity[1]} per world; raise the task's "
                "warp_capacity (contacts and rows per world)")
        return rollouts
