"""The per-control-step computation that both rollout engines share.

An engine only steps physics and reads `Readings`; everything the policy, the passivity layer
and the task compute from them happens here, once, so that the MJX and native engines cannot
drift apart.

Reward convention (that of gym-style environments, and of the authors' environment files): the
reward of control step t is evaluated at the state that step led to, with the wrench it
applied, `r_t = task.reward_terms(observation_{t+1}, u_t, is_final=(t == T - 1))`. The final
reward is thus evaluated at the state after the last control step, where success and the
position error are judged too. An engine evaluates `control_step` at every state
t = 0, ..., T, passing the previous wrench and the tank; the record at t = 0 carries no reward
(nothing led there), and `summarize_records` drops it.

The passivity layer (`imogic_jax.passivity`): at every state the observer books the energy the
held torques and the potential exchanged over the last period (P1) into the tank (P2), which
starts full at `tank_capacity * V_0`. With `Layer.gate` the wrench then goes through the gate;
without it the policy's wrench is applied unchanged and only the energy is recorded.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco

from imogic_jax import passivity, policy
from imogic_jax.arrays import Array
from imogic_jax.policy import IMogicParams
from imogic_jax.tasks.base import Observation, Readings, Task

PASSIVITY_MODES = ("tank", "off")
DEFAULT_TANK_CAPACITY = passivity.DEFAULT_TANK_CAPACITY


@dataclasses.dataclass(frozen=True)
class Layer:
    """The passivity layer's settings (static: part of a compiled rollout's identity)."""

    gate: bool = True  # False: record the energy balance, apply the policy's wrench unchanged
    tank_capacity: float = DEFAULT_TANK_CAPACITY  # Z_0 = Z_max, as a fraction of V_0

    @staticmethod
    def from_mode(mode: str, tank_capacity: float = DEFAULT_TANK_CAPACITY) -> "Layer":
        """`tank` (the gate on) or `off` (the paper's controller; the observer still records)."""
        from imogic_jax.validation import is_number, require

        require(mode in PASSIVITY_MODES, "passivity", mode, f"one of {PASSIVITY_MODES}")
        require(is_number(tank_capacity) and 0.0 <= tank_capacity < 1.0, "tank_capacity", tank_capacity,
                "a fraction of V_0 in [0, 1)")
        return Layer(gate=mode == "tank", tank_capacity=float(tank_capacity))


DEFAULT_LAYER = Layer()


class StepRecord(NamedTuple):
    """What one simulation contributes at one state; engines stack these to (B, T+1, ...)."""

    qpos: Array  # (nq,)
    s: Array  # (D,)
    sd: Array  # (D,)
    lyapunov: Array  # ()        V(s, sd) = 1/2 sd^T Lambda sd + Phi(s), with the task-space inertia
    force: Array  # ()           |u| of the wrench commanded at this state
    reward_terms: dict[str, Array]  # name -> (): terms of the step that led here
    success: Array  # ()         bool, task.success at this state
    position_error: Array  # ()
    healthy: Array  # ()         bool: state, controls and V finite and within mjMAXVAL
    energy_output: Array  # ()   delta of (P1) over the step that led here (0 at t = 0)
    tank_level: Array  # ()      Z after booking it
    gate_acted: Array  # ()      bool: the wrench commanded here is not the policy's
    wrench_change: Array  # ()   |u - u_p| / |u_p| of that wrench


def _within_bounds(x: Array) -> Array:
    # MuJoCo's C engine treats |x| > mjMAXVAL as divergence (mj_checkPos, mj_checkVel and the
    # control check); applying the same bound here makes both engines flag the same rollouts.
    return jnp.all(jnp.abs(x) <= mujoco.mjMAXVAL)


def initial_tank(task: Task, readings: Readings) -> passivity.Tank:
    """A placeholder tank of the right shapes; `control_step` fills it at t = 0."""
    s = task.observe(readings).s
    return passivity.start(jnp.zeros((), s.dtype), readings.qpos, s, task.model.nv)


class _Begun(NamedTuple):
    """What a control step knows before the gate: the policy's view, the tank, the wrench."""

    observation: Observation
    lyapunov: Array  # ()
    tank: passivity.Tank
    delta: Array  # ()
    policy_wrench: Array  # (D,)
    model: passivity.HoldModel | None  # the task's hold model (None without the gate)
    predicted: Array  # ()  the policy's wrench's predicted energy over the hold (0 without the gate)
    fits: Array  # ()  bool: the policy's wrench fits the tank (always True without the gate)


def _begin(task: Task, layer: Layer, params: IMogicParams, readings: Readings, tank: passivity.Tank,
           is_first: Array) -> _Begun:
    observation = task.observe(readings)
    s = observation.s
    lyapunov = policy.lyapunov(params, s, observation.sd, observation.inertia)
    policy_wrench = policy.wrench(params, s, observation.sd)
    model = None
    if layer.gate:
        # The observer's potential difference (the last step) and the gate's (the next, predicted)
        # in one evaluation: on a CPU the cost of these small programs is in their operations.
        model = task.hold_model(readings, observation)
        displacement = passivity.displacement(model, policy_wrench)
        starts = jnp.stack([tank.previous_s, s])
        steps = jnp.stack([s - tank.previous_s, model.jacobian @ displacement])
        differences = jax.vmap(policy.potential_difference, in_axes=(None, 0, 0))(params, starts, steps)
        booked, delta = passivity.observe(tank, params, readings.qpos, s, potential_change=differences[0])
        predicted = passivity.predicted_energy(params, s, model, policy_wrench, potential_change=differences[1])
    else:
        booked, delta = passivity.observe(tank, params, readings.qpos, s)
        predicted = jnp.zeros_like(lyapunov)
    started = passivity.start(layer.tank_capacity * lyapunov, readings.qpos, s, task.model.nv)
    tank = passivity.Tank(*(jnp.where(is_first, new, old) for new, old in zip(started, booked, strict=True)))
    fits = predicted <= tank.level if layer.gate else jnp.asarray(True)
    return _Begun(observation, lyapunov, tank, jnp.where(is_first, 0.0, delta), policy_wrench, model, predicted,
                  fits)


def _gate(task: Task, params: IMogicParams, begun: _Begun) -> passivity.Gate:
    assert begun.model is not None  # _begin computed it: the gate is on
    # The gate decides on `_begin`'s prediction, so that a simulation whose wrench fits gets the same
    # numbers whether or not another simulation of the batch made the fallback run.
    return passivity.gate(params, begun.observation.s, begun.model, begun.policy_wrench, begun.tank.level,
                          task.timing.control_dt, policy_energy=begun.predicted)


def _ungated(begun: _Begun) -> passivity.Gate:
    zero = jnp.zeros_like(begun.lyapunov)
    return passivity.Gate(begun.policy_wrench, jnp.zeros_like(begun.fits), zero, begun.predicted)


def _finish(task: Task, readings: Readings, begun: _Begun, gate: passivity.Gate,
            previous_wrench: Array, is_final: Array) -> tuple[Array, Array, passivity.Tank, StepRecord]:
    observation, wrench = begun.observation, gate.wrench
    ctrl = task.command(readings, observation, wrench)
    tank = passivity.hand_over(begun.tank, readings.qpos, observation.s, task.applied_torque(ctrl))
    healthy = (
        _within_bounds(readings.qpos)
        & _within_bounds(readings.qvel)
        & _within_bounds(ctrl)
        & jnp.isfinite(begun.lyapunov)
    )
    record = StepRecord(
        qpos=readings.qpos,
        s=observation.s,
        sd=observation.sd,
        lyapunov=begun.lyapunov,
        force=jnp.linalg.norm(wrench),
        reward_terms=task.reward_terms(observation, previous_wrench, is_final),
        success=task.success(observation),
        position_error=task.position_error(observation),
        healthy=healthy,
        energy_output=begun.delta,
        tank_level=tank.level,
        gate_acted=gate.acted,
        wrench_change=gate.relative_change,
    )
    return ctrl, wrench, tank, record


def control_step(
    task: Task,
    layer: Layer,
    params: IMogicParams,
    readings: Readings,
    previous_wrench: Array,
    tank: passivity.Tank,
    is_first: Array,
    is_final: Array,
) -> tuple[Array, Array, passivity.Tank, StepRecord]:
    """One simulation at one control step: observer, policy, gate, controls, reward, V, health.

    Args:
      task: the task, which maps readings to the policy's state and wrenches to controls.
      layer: the passivity layer's settings.
      params: one i-MOGIC parameter set, (D, D), (K, D, D), ... leaves.
      readings: the simulator's quantities at the current state.
      previous_wrench: (D,) the wrench applied by the previous control step (any value at t = 0).
      tank: the passivity layer's tank after the previous step (any value of its shapes at t = 0).
      is_first: () bool, whether this is the start state (the tank starts full here).
      is_final: () bool, whether this is the state after the last control step.

    Returns:
      ctrl (nu,) to apply, the wrench u (D,), the tank, and the step's record.
    """
    begun = _begin(task, layer, params, readings, tank, is_first)
    gate = _gate(task, params, begun) if layer.gate else _ungated(begun)
    return _finish(task, readings, begun, gate, previous_wrench, is_final)


def batched_control_step(
    task: Task,
    layer: Layer,
    params: IMogicParams,
    readings: Readings,
    previous_wrench: Array,
    tank: passivity.Tank,
    is_first: Array,
    is_final: Array,
    *,
    skip_unneeded_fallback: bool = True,
) -> tuple[Array, Array, passivity.Tank, StepRecord]:
    """`control_step` over a batch: a leading axis on every argument but the two flags.

    With `skip_unneeded_fallback` it runs the gate's fallback only when some simulation's wrench
    does not fit its tank, without its cost at the steps that need none (most of them), for a
    CPU. Without, the fallback runs at every step and no branch is taken, for a GPU, which would
    read a branch's predicate back to the host at every control step and idle meanwhile. Both
    give the results of `jax.vmap(control_step)`.
    """

    def per_simulation(function, *batched):
        return jax.vmap(function)(*batched)

    begun = per_simulation(lambda p, r, t: _begin(task, layer, p, r, t, is_first), params, readings, tank)
    gate = jax.vmap(_ungated)(begun)
    if layer.gate and skip_unneeded_fallback:
        gate = jax.lax.cond(
            jnp.all(begun.fits), lambda: gate,
            lambda: per_simulation(lambda p, b: _gate(task, p, b), params, begun))
    elif layer.gate:
        gate = per_simulation(lambda p, b: _gate(task, p, b), params, begun)
    return per_simulation(lambda r, b, g, w: _finish(task, r, b, g, w, is_final), readings, begun, gate,
                          previous_wrench)
