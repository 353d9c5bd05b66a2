"""Where the Warp engine's rollout time goes: MuJoCo Warp's physics alone, and the control step.

    python -m benchmarks.warp_physics --out results/warp_physics               # a CUDA GPU
    python -m benchmarks.warp_physics --rollout-batch 2 --horizon 2 --worlds 2 --steps 2   # a smoke test

For one task (`--task`, block Task 2 by default), on the device MuJoCo Warp runs on:

- **the rollout against its physics**: one rollout of `--rollout-batch` on the Warp engine (the
  throughput benchmark's policy set: half the initial search distribution, half a training run's
  learned policies), against a jitted scan of the same physics without the control step (the same
  `mjx.step` substeps and readings forward per control step, controls held at zero, from the start
  state). The physics alone runs at rest, where it touches little and costs less than under the
  policies, so it bounds the physics of a rollout from below. Medians of `--repeats` after a first
  call that compiles. Then one more rollout counts how often each MuJoCo Warp function captured
  a CUDA graph anew (`counting_graph_captures`), and with `--graph-cache-max` the engine is timed
  again keeping that many graphs per function. With `--trace DIR`, one more rollout is traced with
  `jax.profiler` (the host's Python functions, the devices' operations).
- **the step along the horizon**: MuJoCo Warp's `step` alone (no JAX), captured as a CUDA graph
  and replayed `--steps` times (run uncaptured on a CPU), with all `--rollout-batch` worlds at the
  rollouts' states of each of `--state-steps` control steps; with its contacts and solver
  iterations. Their mean, times the engine's calls, estimates the physics of a rollout at the
  states it meets.
- **the step by worlds and solver**, at the rollouts' states of mid-horizon (each world one
  rollout's state, cycling through them): per number of worlds (`--worlds`, the task's solver)
  and per solver setting (`--solver`: changes of the task's `mjx_solver`, at `--rollout-batch`
  worlds); and the readings forward without contacts and constraints that the engine runs once
  per control step.
- **the step's stages** (`--no-stages` skips them), at the slowest state along the horizon: each
  of the functions MuJoCo Warp's `step` calls in turn (kinematics, collision, constraint rows, the
  rest of the position stage, velocity, actuation, smooth acceleration, the constraint solver,
  the integrator), each captured as a CUDA graph of its own and replayed `--steps` times, against
  the whole step captured the same way. Their sum exceeds the step by what a graph's launch
  costs, a few microseconds each. The integrator's replays advance the state, so it runs last but
  for the whole step.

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
from benchmarks.trace_summary import newest_trace, operations_by_line, trace_events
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
                  "elliptic": {"cone": "elliptic"}, "pyramidal": {"cone": "pyramidal"},
                  "tolerance1e-6": {"tolerance": 1e-6}, "tolerance1e-5": {"tolerance": 1e-5}}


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

    def control(data, _):
        data = lax.fori_loop(0, task.timing.num_substeps, lambda _, d: step(model, d), data)
        return forward(smooth, data), None

    @jax.jit
    def run(initial_qpos: jax.Array) -> jax.Array:
        data = forward(smooth, jax.vmap(lambda q: template.replace(qpos=q))(initial_qpos))
        return lax.scan(control, data, None, length=horizon)[0].qpos

    return run


def rollout_against_physics(task: Task, batch: int, horizon: int, repeats: int,
                            graph_cache_max: int | None = None, trace: Path | None = None,
                            top: int = 12) -> tuple[dict, np.ndarray]:
    """The engine's rollout and its physics alone, timed; and the rollout's positions (batch, T + 1, nq).

    With `trace`, one more rollout is traced there (`traced_call`). With `graph_cache_max`, the
    engine is timed once more with that many CUDA graphs kept per MuJoCo Warp function (Warp's
    default: 32).
    """
    params = jax.tree.map(jnp.asarray, policy_set(task, batch, LEARNED.get(task.name)))
    starts = np.tile(task.initial_qpos(), (batch, 1))
    engine = make_rollout(task, backend="warp", num_rollouts=batch, horizon=horizon)
    engine_times = timed(lambda: engine(params, starts), repeats)
    physics = physics_only(task, batch, horizon)
    physics_times = timed(lambda: physics(jnp.asarray(starts, jnp.float32)), repeats)
    engine_s, physics_s = engine_times["median_s"], physics_times["median_s"]
    rollouts, captures = counting_graph_captures(lambda: engine(params, starts))
    physics_steps = batch * horizon * task.timing.num_substeps
    row = {"batch": batch, "horizon": horizon, "engine_s": engine_s, "engine_first_call_s": engine_times["first_s"],
           "physics_only_s": physics_s, "physics_only_first_call_s": physics_times["first_s"],
           # (all the call does besides the physics from rest: control steps, the program around
           # the physics, the engine's checks of its inputs, the physics the policies add)
           "outside_physics_share": (engine_s - physics_s) / engine_s,
           "engine_physics_steps_per_second": physics_steps / engine_s,
           # (the final state's physics runs too, and is dropped: `WarpRollout`)
           "calls_per_rollout": {"_step_shim": (horizon + 1) * task.timing.num_substeps, "_forward_shim": horizon + 2},
           "graph_captures": captures}
    if trace is not None:
        row["trace"] = traced_call(lambda: engine(params, starts), trace, top)
    if graph_cache_max is not None:
        for warp_callable in _warp_callables():
            warp_callable.graph_cache_max = graph_cache_max
        times = timed(lambda: engine(params, starts), repeats)
        row["with_graph_cache_max"] = {"graph_cache_max": graph_cache_max, "engine_s": times["median_s"],
                                       "engine_first_call_s": times["first_s"]}
    return row, np.asarray(rollouts.qpos)


def traced_call(run: Callable[[], Any], directory: Path, top: int) -> dict[str, Any]:
    """One call of `run` under `jax.profiler`, traced to `directory`.

    Its wall time, the devices' busy time, and the `top` largest device operations and host Python
    functions (which nest).
    """
    with jax.profiler.trace(str(directory)):  # (no Perfetto trace: BENCHMARKS.md, a traced Warp rollout)
        started = time.perf_counter()
        jax.block_until_ready(run())
        wall_s = time.perf_counter() - started
    operations = operations_by_line(trace_events(newest_trace(directory, "*.trace.json.gz")))
    largest = {kind: [{"name": name, "count": count, "s": us / 1e6}
                      for name, (count, us) in sorted(found.items(), key=lambda item: -item[1][1])[:top]]
               for kind, found in operations.items()}
    return {"wall_s": wall_s, "device_busy_s": sum(us for _, us in operations["device"].values()) / 1e6, **largest}


def _warp_callables() -> list:
    """Warp's `jax_callable`s made so far (MJX's MuJoCo Warp functions), from Warp's private registry."""
    from warp._src.jax import ffi as warp_ffi

    return list(getattr(warp_ffi, "_FFI_CALLABLE_REGISTRY", {}).values())


def state_at(task: Task, qpos: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray]:
    """The rollouts' qpos and qvel at control step `step`, from their positions (batch, T + 1, nq).

    qvel by central differences over the neighbouring control steps.
    """
    last = qpos.shape[1] - 1
    before, after = max(step - 1, 0), min(step + 1, last)
    return qpos[:, step], (qpos[:, after] - qpos[:, before]) / ((after - before) * task.timing.control_dt)


def counting_graph_captures(run: Callable[[], Any]) -> tuple[Any, list[dict]]:
    """`run()`, and how often each MuJoCo Warp function of MJX ran its Python body meanwhile.

    Warp's `jax_callable` (graph mode `WARP`, MJX's default) replays a CUDA graph for a call whose
    buffer addresses it has seen, and otherwise runs the function's Python body to capture a new
    graph, keeping the last `graph_cache_max` graphs of each function. After a first call, a
    function that keeps capturing is one whose buffers cycle through more addresses than that.
    Counts the bodies' runs by wrapping each registered function (in Warp's private registry, so a
    Warp without it reports nothing); without CUDA every call runs the body.
    """
    callables = _warp_callables()
    counts = [0] * len(callables)
    originals = [warp_callable.func for warp_callable in callables]

    def counted(index: int, function: Callable) -> Callable:
        def body(*args, **kwargs):
            counts[index] += 1
            return function(*args, **kwargs)
        body.__module__ = function.__module__  # (Warp loads the function's module by this name)
        return body

    for index, warp_callable in enumerate(callables):
        warp_callable.func = counted(index, warp_callable.func)
    try:
        result = jax.block_until_ready(run())
    finally:
        for warp_callable, original in zip(callables, originals, strict=True):
            warp_callable.func = original
    return result, [{"function": _mjx_function_name(warp_callable.func), "bodies_run": count,
                     "graphs_cached": warp_callable.graph_cache_size, "graph_cache_max": warp_callable.graph_cache_max}
                    for warp_callable, count in zip(callables, counts, strict=True)]


def _mjx_function_name(function: Callable) -> str:
    """The MJX function inside MJX's FFI wrapper `function` (its closure holds it), else its own name."""
    inner = [cell.cell_contents for cell in function.__closure__ or () if callable(cell.cell_contents)
             and getattr(cell.cell_contents, "__name__", "func_wrapper") != "func_wrapper"]
    return getattr(inner[0], "__name__", repr(inner[0])) if inner else function.__name__


def _warp_state(task: Task, solver: dict, worlds: int, qpos: np.ndarray, qvel: np.ndarray):
    """MuJoCo Warp's model and data for `worlds` worlds at the given states (cycled), settled by one step."""
    import mujoco.mjx.third_party.mujoco_warp as mjw

    mj_model = solver_model(task.model, {**task.mjx_solver, **solver})
    model = mjw.put_model(mj_model)
    model.opt.warn_overflow = 0
    capacity = task.warp_capacity
    data = mjw.make_data(mj_model, nworld=worlds, naconmax=worlds * capacity["contacts"], njmax=capacity["rows"])
    _set_state(model, data, qpos, qvel)
    return model, data


def _set_state(model, data, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """`data`'s worlds at the given states (cycled through), settled by one step."""
    import mujoco.mjx.third_party.mujoco_warp as mjw
    import warp as wp

    picks = np.arange(data.nworld) % qpos.shape[0]
    data.qpos.assign(wp.array(qpos[picks].astype(np.float32)))
    data.qvel.assign(wp.array(qvel[picks].astype(np.float32)))
    mjw.step(model, data)
    wp.synchronize()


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


def _step_counts(data) -> dict[str, Any]:
    """The contacts (all worlds) and the solver's iterations (per world) of `data`'s last step."""
    iterations = data.solver_niter.numpy()  # (worlds,)
    return {"contacts": int(data.nacon.numpy()[0]), "solver_iterations_mean": float(iterations.mean()),
            "solver_iterations_max": int(iterations.max())}


def along_the_horizon(task: Task, qpos: np.ndarray, control_steps: list[int], steps: int) -> dict[str, Any]:
    """The step at the rollouts' states of several control steps (the task's solver, all rollouts).

    Their mean, times the engine's calls of a rollout, estimates the physics the rollouts meet,
    which the physics alone from the start state (at rest) understates.
    """
    import mujoco.mjx.third_party.mujoco_warp as mjw

    model, data = _warp_state(task, {}, qpos.shape[0], *state_at(task, qpos, control_steps[0]))
    rows = []
    for control_step in control_steps:
        _set_state(model, data, *state_at(task, qpos, control_step))
        step_ms = 1e3 * _seconds_per_call(lambda: mjw.step(model, data), steps)
        rows.append({"control_step": control_step, "step_ms": step_ms, **_step_counts(data)})
        print(rows[-1], flush=True)
    model.opt.disableflags = int(model.opt.disableflags) | _NO_CONTACTS_OR_CONSTRAINTS
    forward_ms = 1e3 * _seconds_per_call(lambda: mjw.forward(model, data), steps)
    horizon = qpos.shape[1] - 1
    mean_step_ms = float(np.mean([row["step_ms"] for row in rows]))
    estimate_s = 1e-3 * (mean_step_ms * (horizon + 1) * task.timing.num_substeps + forward_ms * (horizon + 2))
    return {"worlds": qpos.shape[0], "rows": rows, "mean_step_ms": mean_step_ms, "readings_forward_ms": forward_ms,
            "physics_of_a_rollout_s": estimate_s}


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
               **_step_counts(data)}
        if solver == "task":
            model.opt.disableflags = int(model.opt.disableflags) | _NO_CONTACTS_OR_CONSTRAINTS
            row["readings_forward_ms"] = 1e3 * _seconds_per_call(
                lambda model=model, data=data: mjw.forward(model, data), steps)
        print(row, flush=True)
        rows.append(row)
    return rows


def _stages(model) -> list[tuple[str, Callable]]:
    """MuJoCo Warp's `step`, function by function in its order, as `forward.step` calls them."""
    import mujoco.mjx.third_party.mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import smooth, types

    integrators = {types.IntegratorType.EULER: mjw.euler, types.IntegratorType.RK4: mjw.rungekutta4,
                   types.IntegratorType.IMPLICITFAST: mjw.implicit, types.IntegratorType.IMPLICIT: mjw.implicit}
    integrator = integrators[model.opt.integrator]

    def rest_of_position(m, d):  # what `fwd_position` runs after kinematics, collision and the rows
        smooth.crb(m, d)
        smooth.tendon_armature(m, d)
        smooth.transmission(m, d)

    return [("kinematics", mjw.fwd_kinematics), ("collision", mjw.collision), ("constraint rows", mjw.make_constraint),
            ("inertia (crb), transmission", rest_of_position), ("velocity", mjw.fwd_velocity),
            ("actuation", mjw.fwd_actuation),
            ("smooth acceleration (factor M, solve)", lambda m, d: mjw.fwd_acceleration(m, d, factorize=True)),
            ("constraint solver", mjw.solve), (f"integrator ({integrator.__name__})", integrator)]


def stage_rows(task: Task, worlds: int, qpos: np.ndarray, qvel: np.ndarray, steps: int) -> dict[str, Any]:
    """The step's stages and the whole step, each replayed alone (ms a call) at `worlds` worlds."""
    import mujoco.mjx.third_party.mujoco_warp as mjw

    model, data = _warp_state(task, {}, worlds, qpos, qvel)
    stages = [{"stage": name, "ms": 1e3 * _seconds_per_call(lambda f=function: f(model, data), steps)}
              for name, function in _stages(model)]
    step_ms = 1e3 * _seconds_per_call(lambda: mjw.step(model, data), steps)
    return {"worlds": worlds, **_step_counts(data), "stages": stages, "step_ms": step_ms,
            "sum_of_stages_ms": sum(row["ms"] for row in stages)}


def markdown(document: dict) -> str:
    """The tables of `document`."""
    rollout = document["rollout"]
    lines = [f"Device: {document['device']}; task {document['task']}", "",
             "| rollout of | engine [s] | physics alone [s] | share outside the physics alone | "
             "engine physics steps/s |",
             "|---|---|---|---|---|",
             f"| {rollout['batch']} x {rollout['horizon']} control steps | {rollout['engine_s']:.3f} | "
             f"{rollout['physics_only_s']:.3f} | {rollout['outside_physics_share']:.0%} | "
             f"{rollout['engine_physics_steps_per_second']:.3g} |", ""]
    captures = [row for row in rollout["graph_captures"] if row["bodies_run"]]
    if captures:
        calls = rollout["calls_per_rollout"]
        lines += ["MuJoCo Warp's functions in one more rollout (their Python bodies run to capture a CUDA graph, "
                  "or at every call without graphs):", "",
                  "| function | calls a rollout | bodies run | graphs cached (most) |", "|---|---|---|---|"]
        lines += [f"| {row['function']} | {calls.get(row['function'], '-')} | {row['bodies_run']} | "
                  f"{row['graphs_cached']} ({row['graph_cache_max']}) |" for row in captures]
        lines.append("")
    if "trace" in rollout:
        trace = rollout["trace"]
        lines += [f"One more rollout under `jax.profiler`: {trace['wall_s']:.3f} s, the device busy "
                  f"{trace['device_busy_s']:.3f} s of it. The largest operations:", "",
                  "| where | operation | count | total [s] |", "|---|---|---|---|"]
        lines += [f"| {where} | `{row['name'][:90]}` | {row['count']} | {row['s']:.3f} |"
                  for kind, where in (("python", "host, Python (nested)"), ("device", "device"))
                  for row in trace[kind]]
        lines.append("")
    if "with_graph_cache_max" in rollout:
        again = rollout["with_graph_cache_max"]
        lines += [f"The engine again with {again['graph_cache_max']} graphs kept per function: "
                  f"{again['engine_s']:.3f} s a rollout (first call {again['engine_first_call_s']:.1f} s).", ""]
    along = document["along_the_horizon"]
    lines += [f"The step at the rollouts' states along the horizon ({along['worlds']} worlds, the task's solver):", "",
              "| state at control step | step [ms] | contacts | solver iterations, mean / max |", "|---|---|---|---|"]
    lines += [f"| {row['control_step']} | {row['step_ms']:.3f} | {row['contacts']} | "
              f"{row['solver_iterations_mean']:.1f} / {row['solver_iterations_max']} |" for row in along["rows"]]
    lines += ["", f"Mean step {along['mean_step_ms']:.3f} ms, readings forward {along['readings_forward_ms']:.3f} ms: "
              f"**{along['physics_of_a_rollout_s']:.3f} s of physics a rollout at these states**, against the engine's "
              f"{rollout['engine_s']:.3f} s.", "",
              "At the middle state:", "",
              "| worlds | solver | step [ms] | physics steps/s | contacts | solver iterations, mean / max | "
             "readings forward [ms] |",
             "|---|---|---|---|---|---|---|"]
    for row in document["steps"]:
        forward = row.get("readings_forward_ms")
        lines.append(f"| {row['worlds']} | {row['solver']} | {row['step_ms']:.3f} | "
                     f"{row['physics_steps_per_second']:.3g} | {row['contacts']} | "
                     f"{row['solver_iterations_mean']:.1f} / {row['solver_iterations_max']} | "
                     f"{'-' if forward is None else f'{forward:.3f}'} |")
    stages = document["stages"]
    if "stages" in stages:
        lines += ["", f"The step's stages at {stages['worlds']} worlds, at the state of control step "
                  f"{stages['control_step']} (the slowest above; {stages['contacts']} contacts), each replayed alone:",
                  "", "| stage | ms | share of the step |", "|---|---|---|"]
        lines += [f"| {row['stage']} | {row['ms']:.3f} | {row['ms'] / stages['step_ms']:.0%} |"
                  for row in stages["stages"]]
        lines += [f"| sum of the stages | {stages['sum_of_stages_ms']:.3f} | "
                  f"{stages['sum_of_stages_ms'] / stages['step_ms']:.0%} |",
                  f"| the whole step | {stages['step_ms']:.3f} | 100% |"]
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
    parser.add_argument("--state-steps", nargs="+", type=positive_integer, default=None,
                        help="control steps whose states the step is timed at; 8 spread over the horizon by default")
    parser.add_argument("--graph-cache-max", type=positive_integer, default=None,
                        help="also time the engine with this many CUDA graphs kept per MuJoCo Warp function")
    parser.add_argument("--trace", type=Path, default=None,
                        help="trace one more rollout with jax.profiler here, and list its largest operations")
    parser.add_argument("--top", type=positive_integer, default=12, help="operations listed per line of the trace")
    parser.add_argument("--no-stages", dest="stages", action="store_false")
    parser.add_argument("--out", type=Path, default=Path("results/warp_physics"))
    args = parser.parse_args(argv)
    reason = warp_available()
    if reason is not None:
        parser.error(reason)
    configure_runtime()
    task = make_task(args.task)
    horizon = task.timing.horizon if args.horizon is None else args.horizon
    if args.state_steps is not None and max(args.state_steps) > horizon:
        parser.error(f"--state-steps must be at most the horizon ({horizon}), got {max(args.state_steps)}")
    state_steps = args.state_steps or sorted({int(step) for step in np.linspace(1, horizon, 8)})
    document: dict[str, Any] = {**machine(), "task": task.name}
    document["rollout"], qpos = rollout_against_physics(task, args.rollout_batch, horizon, args.repeats,
                                                        args.graph_cache_max, args.trace, args.top)
    print(document["rollout"], flush=True)
    document["along_the_horizon"] = along_the_horizon(task, qpos, state_steps, args.steps)
    document["steps"] = step_rows(task, args.worlds, args.solver, *state_at(task, qpos, horizon // 2), args.steps)
    slowest = max(document["along_the_horizon"]["rows"], key=lambda row: row["step_ms"])["control_step"]
    document["stages"] = ({"control_step": slowest,
                           **stage_rows(task, args.rollout_batch, *state_at(task, qpos, slowest), args.steps)}
                          if args.stages else {"skipped": "--no-stages"})
    write_outputs(args.out, "warp_physics", document, markdown(document))


if __name__ == "__main__":
    main()
