"""The MJX engine: the whole batch of rollouts as one jitted program.

`jit(summarize . vmap(rollout))`, where one rollout is a `lax.scan` over control steps with a
`lax.fori_loop` over physics substeps (`mjx.step`) inside. One flat batch axis only: nested
vmaps over contact-rich MJX have failed before (REFERENCE.md, section 4). Runs in JAX's default
precision (float32 unless x64 is enabled), on CPU or an accelerator.
"""

import jax
import jax.numpy as jnp
from jax import lax
from mujoco import mjx

from imogic_jax.policy import IMogicParams
from imogic_jax.rollout.readings import readings_from_mjx
from imogic_jax.rollout.step import StepRecord, control_step
from imogic_jax.rollout.summary import Rollouts, summarize
from imogic_jax.tasks.base import Task


class MjxRollout:
    """Rollouts of `task` for a fixed batch size on MJX; call with validated inputs."""

    def __init__(self, task: Task, *, num_rollouts: int, horizon: int, decimation: int):
        self.num_rollouts = num_rollouts
        model = mjx.put_model(task.model)
        template = mjx.make_data(model)
        num_substeps = task.timing.num_substeps

        def physics(data: mjx.Data) -> mjx.Data:
            return lax.fori_loop(0, num_substeps, lambda _, d: mjx.step(model, d), data)

        def one(params: IMogicParams, initial_qpos: jax.Array) -> StepRecord:
            start = template.replace(qpos=initial_qpos, qvel=jnp.zeros_like(template.qvel))

            def evaluate(data, previous_wrench, is_final):
                readings = readings_from_mjx(model, data, task.site_id, task.body_id)
                return control_step(task, params, readings, previous_wrench, is_final)

            def control(carry, is_final):
                data, previous_wrench, alive = carry
                ctrl, wrench, record = evaluate(data, previous_wrench, is_final)
                alive = alive & record.healthy
                # As MuJoCo's C engine does, a diverged simulation restarts from a finite state
                # (its records stay unhealthy in `summarize`), so that NaNs do not keep the
                # constraint solver at its iteration limit for the whole batch.
                data = jax.tree.map(lambda x, y: jnp.where(alive, x, y), data, start)
                data = data.replace(ctrl=jnp.where(alive, ctrl, 0.0))
                # No physics after the final state. `is_final` is not batched, so this stays a
                # branch under vmap; one scan over all T + 1 states traces and compiles the
                # readings, policy and task once (a separate final evaluation cost the peg
                # ~30% more compile time).
                data = lax.cond(is_final, lambda d: d, physics, data)
                return (data, wrench, alive), record

            carry = (start, jnp.zeros(task.dim, initial_qpos.dtype), jnp.asarray(True))
            _, records = lax.scan(control, carry, jnp.arange(horizon + 1) == horizon)
            return records

        def batch(params: IMogicParams, initial_qpos: jax.Array) -> Rollouts:
            return summarize(jax.vmap(one)(params, initial_qpos), decimation=decimation)

        self.compiled = jax.jit(batch)

    def __call__(self, params: IMogicParams, initial_qpos) -> Rollouts:
        dtype = jnp.zeros(()).dtype  # JAX's default float: float32 unless x64 is on
        params = jax.tree.map(lambda leaf: jnp.asarray(leaf, dtype), params)
        return self.compiled(params, jnp.asarray(initial_qpos, dtype))
