"""The MJX engine: the whole batch of rollouts as one jitted program.

`jit(summarize_records . vmap(rollout))`, where one rollout is a `lax.scan` over control steps with a
`lax.fori_loop` over physics substeps (`mjx.step`) inside. One flat batch axis only: nested
vmaps (population x episodes) over contact-rich MJX have failed before. Runs in JAX's default
precision (float32 unless x64 is enabled), on CPU or an accelerator. The constraint solver is the
task's MJCF's, with the settings of `Task.mjx_solver` where the task gives them (`solver_model`).
"""

import contextlib
import copy
import io
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from jax import lax

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.devices import jit_split
from imogic_jax.rollout.step import Layer, StepRecord, control_step, initial_tank
from imogic_jax.rollout.summary import Rollouts, summarize_records
from imogic_jax.tasks.base import Readings, Task
from imogic_jax.validation import is_int, reject_unknown, require

# MJX takes seconds to import (with warp-lang installed, it imports Warp too), so only the MJX
# and Warp engines import it; without warp-lang its import prints a notice about that backend.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
SOLVER_KEYS = ("iterations", "ls_iterations", "tolerance", "cone")


def solver_model(model: mujoco.MjModel, solver: Mapping[str, Any]) -> mujoco.MjModel:
    """`model` with the constraint-solver settings `solver` (`Task.mjx_solver`); itself if none.

    A model with contacts disabled (a task's `contacts=False`) gets pyramidal cones: without
    contacts the cone changes nothing, and MJX 4.2.0's elliptic-cone solver fails to trace on a
    model without contacts (it indexes with an empty float array).

    Raises:
        ValueError: an unknown key, a count below 1, a tolerance that is not a positive number, or an
            unknown cone.
    """
    no_contacts = bool(model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)
    if not solver and not no_contacts:
        return model
    reject_unknown(solver, SOLVER_KEYS, "MJX solver setting")
    changed = copy.deepcopy(model)
    for key in ("iterations", "ls_iterations"):
        if key in solver:
            require(is_int(solver[key]) and solver[key] >= 1, f"mjx_solver.{key}", solver[key], "an integer >= 1")
            setattr(changed.opt, key, int(solver[key]))
    if "tolerance" in solver:
        tolerance = solver["tolerance"]
        require(isinstance(tolerance, int | float) and not isinstance(tolerance, bool) and tolerance > 0,
                "mjx_solver.tolerance", tolerance, "a number > 0")
        changed.opt.tolerance = float(tolerance)
    if "cone" in solver:
        require(solver["cone"] in CONES, "mjx_solver.cone", solver["cone"], f"one of {tuple(CONES)}")
        changed.opt.cone = CONES[solver["cone"]]
    if no_contacts:
        changed.opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    return changed


def readings_from_mjx(model: mjx.Model, data: mjx.Data, site_id: int, body_id: int) -> Readings:
    """Readings of one MJX simulation at its current state (jittable, vmappable).

    `mjx.step` computes derived quantities before integrating, so they lag the state by one
    physics step; the kinematics, inertia and bias forces are recomputed here.
    """
    data = mjx.kinematics(model, data)
    data = mjx.com_pos(model, data)
    data = mjx.crb(model, data)
    data = mjx.com_vel(model, data)
    data = mjx.rne(model, data)
    data = mjx.passive(model, data)
    site_pos = data.site_xpos[site_id]
    jacp, jacr = mjx.jac(model, data, site_pos, jnp.asarray(body_id))
    return Readings(
        qpos=data.qpos,
        qvel=data.qvel,
        site_pos=site_pos,
        site_rot=data.site_xmat[site_id].reshape(3, 3),
        jacp=jacp.T,
        jacr=jacr.T,
        mass_matrix=mjx.full_m(model, data),
        bias=data.qfrc_bias,
        passive=data.qfrc_passive,
    )


class MjxRollout:
    """Rollouts of `task` for a fixed batch size on MJX; call with validated inputs.

    `mesh` (`devices.batch_mesh`, dividing the batch): each of its devices computes its share of
    the rollouts; None: one program on the default device.
    """

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int, layer: Layer,
                 mesh: jax.sharding.Mesh | None = None):
        self.num_rollouts = num_rollouts
        model = mjx.put_model(solver_model(task.model, task.mjx_solver))
        template = mjx.make_data(model)
        num_substeps = task.timing.num_substeps

        def physics(data: mjx.Data) -> mjx.Data:
            return lax.fori_loop(0, num_substeps, lambda _, d: mjx.step(model, d), data)

        def one(params: IMogicParams, initial_qpos: jax.Array) -> StepRecord:
            start = template.replace(qpos=initial_qpos, qvel=jnp.zeros_like(template.qvel))

            def read(data):
                return readings_from_mjx(model, data, task.site_id, task.body_id)

            def control(carry, step):
                data, previous_wrench, tank, alive = carry
                is_first, is_final = step
                ctrl, wrench, tank, record = control_step(
                    task, layer, params, read(data), previous_wrench, tank, is_first, is_final)
                alive = alive & record.healthy
                # As MuJoCo's C engine does, a diverged simulation restarts from a finite state
                # (its records stay unhealthy in `summarize_records`), so that NaNs do not keep the
                # constraint solver at its iteration limit for the whole batch.
                data = jax.tree.map(lambda x, y: jnp.where(alive, x, y), data, start)
                data = data.replace(ctrl=jnp.where(alive, ctrl, 0.0))
                # The final state's physics runs too and its state is dropped (1 control step of
                # T + 1): a branch on `is_final` would be a conditional, whose predicate a GPU
                # reads back to the host at every control step. One scan over all T + 1 states
                # traces and compiles the readings, policy and task once (a separate final
                # evaluation cost the peg ~30% more compile time).
                return (physics(data), wrench, tank, alive), record

            carry = (start, jnp.zeros(task.dim, initial_qpos.dtype), initial_tank(task, read(start)), jnp.asarray(True))
            steps = jnp.arange(horizon + 1)
            _, records = lax.scan(control, carry, (steps == 0, steps == horizon))
            return records

        def batch(params: IMogicParams, initial_qpos: jax.Array) -> Rollouts:
            return summarize_records(jax.vmap(one)(params, initial_qpos), decimation=decimation)

        self.compiled = jit_split(batch, mesh, num_split=2)

    def __call__(self, params: IMogicParams, initial_qpos) -> Rollouts:
        """Rolls out `params` (JAX's default float) from `initial_qpos` (num_rollouts, nq)."""
        return self.compiled(params, jnp.asarray(initial_qpos, params.base_stiffness.dtype))
