"""The per-control-step computation that both rollout engines share.

An engine only steps physics and reads `Readings`; everything the policy and the task compute
from them happens here, once, so that the MJX and native engines cannot drift apart.

Reward convention (that of gym-style environments, and of the authors' environment files): the
reward of control step t is evaluated at the state that step led to, with the wrench it
applied, `r_t = task.reward_terms(observation_{t+1}, u_t, is_final=(t == T - 1))`. The final
reward is thus evaluated at the state after the last control step, where success and the
position error are judged too. An engine evaluates `control_step` at every state
t = 0, ..., T, passing the previous wrench; the record at t = 0 carries no reward (nothing led
there), and `summarize_records` drops it.
"""

from typing import NamedTuple

import jax.numpy as jnp
import mujoco

from imogic_jax import policy
from imogic_jax.arrays import Array
from imogic_jax.policy import IMogicParams
from imogic_jax.tasks.base import Readings, Task


class StepRecord(NamedTuple):
    """What one simulation contributes at one state; engines stack these to (B, T+1, ...)."""

    qpos: Array  # (nq,)
    s: Array  # (D,)
    sd: Array  # (D,)
    lyapunov: Array  # ()        V(s, sd) of eq. (4) with the task-space inertia
    force: Array  # ()           |u| of the wrench commanded at this state
    reward_terms: dict[str, Array]  # name -> (): terms of the step that led here
    success: Array  # ()         bool, task.success at this state
    position_error: Array  # ()
    healthy: Array  # ()         bool: state, controls and V finite and within mjMAXVAL


def _within_bounds(x: Array) -> Array:
    # MuJoCo's C engine treats |x| > mjMAXVAL as divergence (mj_checkPos, mj_checkVel and the
    # control check); applying the same bound here makes both engines flag the same rollouts.
    return jnp.all(jnp.abs(x) <= mujoco.mjMAXVAL)


def control_step(
    task: Task,
    params: IMogicParams,
    readings: Readings,
    previous_wrench: Array,
    is_final: Array,
) -> tuple[Array, Array, StepRecord]:
    """One simulation at one control step: policy, controls, reward, V and health.

    Args:
      task: the task, which maps readings to the policy's state and wrenches to controls.
      params: one i-MOGIC parameter set, (D, D), (K, D, D), ... leaves.
      readings: the simulator's quantities at the current state.
      previous_wrench: (D,) the wrench applied by the previous control step (any value at t = 0).
      is_final: () bool, whether this is the state after the last control step.

    Returns:
      ctrl (nu,) to apply, the wrench u (D,), and the step's record.
    """
    observation = task.observe(readings)
    wrench = policy.wrench(params, observation.s, observation.sd)
    ctrl = task.command(readings, observation, wrench)
    lyapunov = policy.lyapunov(params, observation.s, observation.sd, observation.inertia)
    healthy = (
        _within_bounds(readings.qpos)
        & _within_bounds(readings.qvel)
        & _within_bounds(ctrl)
        & jnp.isfinite(lyapunov)
    )
    record = StepRecord(
        qpos=readings.qpos,
        s=observation.s,
        sd=observation.sd,
        lyapunov=lyapunov,
        force=jnp.linalg.norm(wrench),
        reward_terms=task.reward_terms(observation, previous_wrench, is_final),
        success=task.success(observation),
        position_error=task.position_error(observation),
        healthy=healthy,
    )
    return ctrl, wrench, record
