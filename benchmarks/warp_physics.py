"""Where the Warp engine's rollout time goes: MuJoCo Warp's physics alone, and the control step.

    python -m benchmarks.warp_physics --out results/warp_physics               # a CUDA GPU
    python -m benchmarks.warp_physics --rollout-batch 2 --horizon 2 --worlds 2 --steps 2   # a smoke test

For one task (`--task`, block Task 2 by default), on the device MuJoCo Warp runs on:

- **the rollout against its physics**: one rollout of `--rollout-batch` on the Warp engine (the
  throughput benchmark's policy set: half the initial search distribution, half a training run's
  learned policies), against a jitted scan of the same physics without the control step (the same
  `mjx.step` substeps and readings forward per control step, controls held at zero). The
  difference bounds what the control step costs between the physics calls (the readings, the
  policy, the passivity layer and the records) from above: at rest from the start state the
  physics touches little and costs less than under the policies (BENCHMARKS.md, 2026-12-22; the
  captured step below, at the rollouts' mid-horizon states, is the physics they meet). Medians of
  `--repeats` after a first call that compiles.
- **the physics step alone** (no JAX): MuJoCo Warp's `step` captured as a CUDA graph and replayed
  `--steps` times (run uncaptured on a CPU), per number of worlds (`--worlds`) and solver setting
  (`--solver`: changes of the task's `mjx_solver`, at `--rollout-batch` worlds), from states the
  rollouts visited (each world one rollout's state at mid-horizon, cycling through them); physics
  steps per second; and the readings forward without contacts and constraints that the engine runs
  once per control step.
- **the step's functions by time** (CUDA only; `--no-breakdown` skips it): MuJoCo Warp's
  `EventTracer` around uncaptured steps at `--rollout-batch` worlds; their times include each
  launch's cost, which a captured graph does not pay, so they show shares, not the step's time.

Writes `warp_physics.json` (with the device and versions) and `warp_physics.md` to `--out`.
"""

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from benchmarks.throughput import LEARNED, policy_set, positive_integer
from benchmarks.training_runs import machine, timed, write_outputs
from imogic_jax.rollout import make_rollout
from imogic_jax.rollout.mjx_engine import mjx, solver_model
from imogic_jax.rollout.warp_engine import _NO_CONTACTS_OR_CONSTRAINTS, warp_available
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, make_task
from imogic_jax.tasks.base import Task

# Changes of the task's solver settings (`Task.mjx_solver`) that `--solver` can name.
SOLVER_CHANGES = {"task": {}, "newton2_ls4": {"iterations": 2, "ls_iterations": 4},
                  "newton1_ls2": {"iterations": 1, "ls_iterations": 2},
                  "elliptic": {"cone": "elliptic"}, "pyramidal": {"cone": "pyramidal"}}


def physics_only(task: Task, batch: int, horizon: int) -> Callable[[jax.Array], jax.Array]:
    """The Warp engine's physics for `horizon` control steps, without the control step (jitted).

    Per control step the task's substeps of `mjx.step` and the readings forward without contacts
    and constraints, as `WarpRollout` runs them; returns the final qpos (batch, nq).
    """
    mj_model = solver_model(task.model, task.mjx_solver)
    model = mjx.put_model(mj_model, impl="warp")
    model = model.tree_replace({"opt._impl.warn_overflow": 0})  # (the capped solver reaches its caps by design)
    smooth = model.tree_replace({"opt.disableflags": int(model.opt.disableflags) | _NO_CONTACTS_OR_CONSTRAINTS})
    capacity = task.warp_capacity
    template = mjx.make_data(mj_model, impl="warp", naconmax=batch * capacity["contacts"], njmax=capacity["rows"])
    step = jax.vmap(mjx.step, in_axes=(None, 0))
    forward = jax.vmap(mjx.forward, in_axes=(None, 0))

    def control(model, smooth, data):
        data = lax.fori_loop(0, task.timing.num_substeps, lambda _, d: step(model, d), data)
        return forward(smooth, data)

    @jax.jit
    def run(initial_qpos: jax.Array, model, smooth, template) -> jax.Array:
        # (the models and the template as arguments, as the engine passes them: `WarpRollout`)
        data = forward(smooth, jax.vmap(lambda q: template.replace(qpos=q))(initial_qpos))
        return lax.scan(lambda d, _: (control(model, smooth, d), None), data, None, length=horizon)[0].qpos

    return lambda initial_qpos: run(initial_qpos, model, smooth, template)


def rollout_against_physics(task: Task, batch: int, horizon: int, repeats: int) -> tuple[dict, np.ndarray, np.ndarray]:
    """The engine's rollout and its physics alone, timed; and the states at mid-horizon (qpos, qvel)."""
    params = jax.tree.map(jnp.asarray, policy_set(task, batch, LEARNED.get(task.name)))
    starts = np.tile(task.initial_qpos(), (batch, 1))
    engine = make_rollout(task, backend="warp", num_rollouts=batch, horizon=horizon)
    engine_times = timed(lambda: engine(params, starts), repeats)
    physics = physics_only(task, batch, horizon)
    physics_times = timed(lambda: physics(jnp.asarray(starts, jnp.float32)), repeats)
    engine_s, physics_s = engine_times["median_s"], physics_times["median_s"]
    qpos = np.asarray(engine(params, starts).qpos)  # (batch, T + 1, nq)
    middle = horizon // 2
    qvel = (qpos[:, min(middle + 1, horizon)] - qpos[:, max(middle - 1, 0)]) / (2 * task.timing.control_dt)
    physics_steps = batch * horizon * task.timing.num_substeps
    row = {"batch": batch, "horizon": horizon, "engine_s": engine_s, "engine_first_call_s": engine_times["first_s"],
           "physics_only_s": physics_s, "physics_only_first_call_s": physics_times["first_s"],
           "control_step_share": (engine_s - physics_s) / engine_s,
           "engine_physics_steps_per_second": physics_steps / engine_s}
    return row, qpos[:, middle], qvel


def _warp_state(task: Task, solver: dict, worlds: int, qpos: np.ndarray, qvel: np.ndarray):
    """MuJoCo Warp's model and data for `worlds` worlds at the given states (cycled), settled by one step."""
    import mujoco.mjx.third_party.mujoco_warp as mjw
    import warp as wp

    mj_model = solver_model(task.model, {**task.mjx_solver, **solver})
    model = mjw.put_model(mj_model)
    model.opt.warn_overflow = 0
    capacity = task.warp_capacity
    data = mjw.make_data(mj_model, nworld=worlds, naconmax=worlds * capacity["contacts"], njmax=capacity["rows"])
    picks = np.arange(worlds) % qpos.shape[0]
    data.qpos.assign(wp.array(qpos[picks].astype(np.float32)))
    data.qvel.assign(wp.array(qvel[picks].astype(np.float32)))
    mjw.step(model, data)
    wp.synchronize()
    return model, data


def _seconds_per_call(function: Callable[[], None], count: int) -> float:
    """Seconds per call of `function` (MuJoCo Warp work): replayed as a CUDA graph where it can be."""
    import warp as wp

    if wp.get_device().is_cuda:
        with wp.ScopedCapture() as capture:
            function()
        call = lambda: wp.capture_launch(capture.graph)  # noqa: E731
    else:
        call = function
    call()
    wp.synchronize()
    started = time.perf_counter()
    for _ in range(count):
        call()
    wp.synchronize()
    return (time.perf_counter() - started) / count


def step_rows(task: Task, worlds: list[int], solvers: list[str], qpos: np.ndarray, qvel: np.ndarray,
              steps: int) -> list[dict]:
    """The physics step alone per number of worlds (the task's solver), then per solver at `qpos`'s count."""
    import mujoco.mjx.third_party.mujoco_warp as mjw

    rows = []
    for count, solver in [(count, "task") for count in worlds] + [(qpos.shape[0], name) for name in solvers
                                                                    if name != "task"]:
        model, data = _warp_state(task, SOLVER_CHANGES[solver], count, qpos, qvel)
        step_s = _seconds_per_call(lambda model=model, data=data: mjw.step(model, data), steps)
        row = {"worlds": count, "solver": solver, "step_ms": step_s * 1e3, "physics_steps_per_second": count / step_s,
               "contacts": int(data.nacon.numpy()[0])}
        if solver == "task":
            model.opt.disableflags = int(model.opt.disableflags) | _NO_CONTACTS_OR_CONSTRAINTS
            row["readings_forward_ms"] = 1e3 * _seconds_per_call(
                lambda model=model, data=data: mjw.forward(model, data), steps)
        print(row, flush=True)
        rows.append(row)
    return rows


def breakdown(task: Task, worlds: int, qpos: np.ndarray, qvel: np.ndarray, steps: int) -> dict[str, Any]:
    """The step's functions (nested) by mean ms per call, from MuJoCo Warp's EventTracer."""
    import mujoco.mjx.third_party.mujoco_warp as mjw
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src import warp_util

    if not wp.get_device().is_cuda:
        return {"skipped": "MuJoCo Warp's event tracer times CUDA events: a CUDA device only"}
    model, data = _warp_state(task, {}, worlds, qpos, qvel)
    with warp_util.EventTracer(enabled=True) as tracer:
        for _ in range(steps):
            mjw.step(model, data)
        wp.synchronize()
        trace = tracer.trace()

    def tree(node: dict) -> dict[str, Any]:
        return {name: {"ms": sum(events) / max(len(events), 1), "calls": len(events), "inside": tree(inside)}
                for name, (events, inside) in node.items()}

    return {"worlds": worlds, "functions": tree(trace)}


def markdown(document: dict) -> str:
    """The tables of `document`."""
    rollout = document["rollout"]
    lines = [f"Device: {document['device']}; task {document['task']}", "",
             "| rollout of | engine [s] | physics alone [s] | control step's share | engine physics steps/s |",
             "|---|---|---|---|---|",
             f"| {rollout['batch']} x {rollout['horizon']} control steps | {rollout['engine_s']:.3f} | "
             f"{rollout['physics_only_s']:.3f} | {rollout['control_step_share']:.0%} | "
             f"{rollout['engine_physics_steps_per_second']:.3g} |", "",
             "| worlds | solver | step [ms] | physics steps/s | contacts | readings forward [ms] |",
             "|---|---|---|---|---|---|"]
    for row in document["steps"]:
        forward = row.get("readings_forward_ms")
        lines.append(f"| {row['worlds']} | {row['solver']} | {row['step_ms']:.3f} | "
                     f"{row['physics_steps_per_second']:.3g} | {row['contacts']} | "
                     f"{'-' if forward is None else f'{forward:.3f}'} |")
    functions = document["breakdown"].get("functions")
    if functions:
        lines += ["", f"The step's functions at {document['breakdown']['worlds']} worlds (uncaptured, mean ms a call):",
                  "", "| function | ms |", "|---|---|"]

        def add(node: dict, depth: int) -> None:
            for name, entry in sorted(node.items(), key=lambda item: -item[1]["ms"]):
                lines.append(f"| {'&nbsp;' * 4 * depth}{name} | {entry['ms']:.3f} |")
                if depth < 2:
                    add(entry["inside"], depth + 1)

        add(functions, 0)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--rollout-batch", type=positive_integer, default=15360)
    parser.add_argument("--horizon", type=positive_integer, default=None, help="control steps; the task's by default")
    parser.add_argument("--repeats", type=positive_integer, default=3)
    parser.add_argument("--worlds", nargs="+", type=positive_integer, default=[4096, 15360, 65536])
    parser.add_argument("--solver", nargs="+", choices=tuple(SOLVER_CHANGES), default=list(SOLVER_CHANGES))
    parser.add_argument("--steps", type=positive_integer, default=100, help="replays of the step per timing")
    parser.add_argument("--no-breakdown", dest="breakdown", action="store_false")
    parser.add_argument("--out", type=Path, default=Path("results/warp_physics"))
    args = parser.parse_args(argv)
    reason = warp_available()
    if reason is not None:
        parser.error(reason)
    configure_runtime()
    task = make_task(args.task)
    horizon = task.timing.horizon if args.horizon is None else args.horizon
    document: dict[str, Any] = {**machine(), "task": task.name}
    document["rollout"], qpos, qvel = rollout_against_physics(task, args.rollout_batch, horizon, args.repeats)
    print(document["rollout"], flush=True)
    document["steps"] = step_rows(task, args.worlds, args.solver, qpos, qvel, args.steps)
    document["breakdown"] = (breakdown(task, args.rollout_batch, qpos, qvel, min(args.steps, 3)) if args.breakdown
                             else {"skipped": "--no-breakdown"})
    write_outputs(args.out, "warp_physics", document, markdown(document))


if __name__ == "__main__":
    main()
