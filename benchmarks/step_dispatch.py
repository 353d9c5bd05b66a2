"""The native loop's per-step dispatch against the two designs without it, on this CPU.

    python -m benchmarks.step_dispatch --out results/step_dispatch
    python -m benchmarks.step_dispatch --horizon 3 --repeats 1     # a smoke test

The native loop (`rollout.native_engine.NativeLoopRollout`, `backend=native_loop`) calls one
jitted control step per control step from a Python loop. An issue asked for a CPU engine without
that dispatch: (a) a NumPy twin of the step over the batch, or (b) one compiled call per rollout
that reaches the physics from inside the program. The native engine (`backend=native`) is (b),
built with an XLA FFI kernel in C++ (`rollout.native_kernel`). For `--task` at `--num-rollouts`
rollouts, this measures:

- both engines: their whole rollout (the loop's physics, packing, dispatch and step; the
  compiled program's physics, readings and step), over horizon + 1 control steps, with the
  throughput benchmark's policies from the task's start; and the bare dispatch round trip, a
  trivial jitted function called as often on a NumPy array of the loop's packed inputs' size,
  its result read back: what design (b) saves per step;
- design (b) through Python instead of the kernel: a jitted `lax.scan` of as many steps whose
  body calls a host function (a trivial NumPy operation, no physics) through
  `jax.pure_callback` and `io_callback(ordered=True)`;
- design (a): the primitive equations of the control step's jaxpr (`batched_control_step` with
  `skip_unneeded_fallback=True`, as the engine runs it), on the common path (each `cond` by its
  smaller branch, which skips the gate's fallback) and with the fallback (the larger). The
  twin's cost is an ESTIMATE, not a measured twin: the sum over the common path's equations of
  NumPy's cost of one operation of their kind (`cost_kind`: `COST_KIND`, a dot_general with
  batch axes priced as the cheaper of np.matmul and np.einsum, a primitive of no kind as
  np.add), measured on arrays of the step's shapes (rollouts, K, D); over its arithmetic
  (without `FREE_RESHAPES`, which a twin written by hand gets from broadcasting) and over every
  equation. A twin written by hand may need fewer or more operations than the jaxpr. Against
  it: the jitted step alone, `STEP_CALLS` steps called from Python (each of its arrays passed
  in and out, which the engine packs into a few) and in one jitted scan (its computation
  alone), on each path (`TANK_LEVELS`: a full tank takes the common path, an overdrawn one runs
  the fallback at every step; the steps whose gate acted are counted to show which ran).

Times are medians of `--repeats` after a first call that compiles; NumPy's per-operation costs
are the fastest of `--repeats`. Prints each result as it is measured and writes
`step_dispatch.json` (with the device and versions) and `step_dispatch.md` to `--out`.
"""

import argparse
import collections
import functools
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax
from jax.experimental import io_callback
from jax.extend.core import Jaxpr

from benchmarks.control_step import DRIFT, start_readings
from benchmarks.throughput import LEARNED, policy_set, positive_integer
from benchmarks.training_runs import machine, timed, write_outputs
from imogic_jax.rollout import make_rollout
from imogic_jax.rollout.readings import FIELDS
from imogic_jax.rollout.step import DEFAULT_LAYER, batched_control_step, initial_tank
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, Task, make_task

STEP_CALLS = 200  # calls of the jitted step alone per timed repeat
OPERATION_LOOPS = 2000  # calls of one NumPy operation per timed repeat
FREE_RESHAPES = ("broadcast_in_dim", "squeeze", "reshape", "convert_element_type")
# The NumPy operation whose measured cost prices an equation of each primitive.
COST_KIND = {
    **dict.fromkeys(("add", "sub", "neg", "max", "min", "abs", "sign", "gt", "ge", "lt", "le", "eq", "ne", "and",
                     "or", "not", "is_finite"), "np.add"),
    **dict.fromkeys(("mul", "div", "integer_pow"), "np.multiply"),
    **dict.fromkeys(("exp", "expm1", "log", "log1p", "sqrt", "rsqrt", "tanh"), "np.exp"),
    "select_n": "np.where",
    **dict.fromkeys(("reduce_sum", "reduce_max", "reduce_min", "reduce_and", "reduce_or"), "np.add.reduce"),
    **dict.fromkeys((*FREE_RESHAPES, "transpose"), "reshape"),
}
MIDDLE_STEP = (np.bool_(False), np.bool_(False))  # is_first, is_final
# Tank levels (J) that send the step down each path (its cost does not depend on the numbers
# otherwise): a full tank fits every wrench, as the engine's rollouts from the start state do at
# all states but about one; an overdrawn one fits none, so the gate's fallback runs at every step.
TANK_LEVELS = {"common_path": 1e6, "fallback_every_step": -1e6}
BATCHED_MATMUL = "batched product"  # np.matmul or np.einsum, whichever is cheaper
CALLBACKS: dict[str, Callable[..., Any]] = {"pure_callback": jax.pure_callback,
                                            "io_callback_ordered": functools.partial(io_callback, ordered=True)}


def us_per_step(seconds: float, steps: int) -> float:
    return 1e6 * seconds / steps


def engine_rollout(task: Task, backend: str, params, num_rollouts: int, horizon: int, repeats: int) -> float:
    """A native engine's whole rollout (`backend` native or native_loop): microseconds per control step."""
    rollout = make_rollout(task, backend=backend, num_rollouts=num_rollouts, horizon=horizon,
                           group_size=num_rollouts)
    starts = np.tile(task.initial_qpos(), (num_rollouts, 1))
    return us_per_step(timed(lambda: rollout(params, starts), repeats)["median_s"], horizon + 1)


def packed_inputs_size(task: Task) -> int:
    """Values per simulation of the fields the native engines read at every control step."""
    data = mujoco.MjData(task.model)
    return sum(np.size(getattr(data, name)) for name in FIELDS) + 1  # and whether it is alive


def dispatch_round_trip(shape: tuple[int, int], steps: int, repeats: int) -> float:
    """Microseconds per call of a trivial jitted function on a NumPy array of `shape`, read back."""
    trivial = jax.jit(lambda packed: packed + 1)

    def loop():
        packed = np.zeros(shape, np.float32)
        for _ in range(steps):
            packed = np.asarray(trivial(packed))
        return packed

    return us_per_step(timed(loop, repeats)["median_s"], steps)


def compiled_rollout(callback: Callable, shape: tuple[int, int], steps: int, repeats: int) -> float:
    """Microseconds per step of one jitted scan whose body calls the host through `callback`."""
    result = jax.ShapeDtypeStruct(shape, jnp.float32)

    def body(packed, _):
        # The host function stands in for the physics: it takes the controls, returns the readings.
        return callback(lambda controls: np.asarray(controls) + 1, result, packed) * 0.5, None

    rollout = jax.jit(lambda packed: lax.scan(body, packed, length=steps)[0])
    packed = jnp.zeros(shape, jnp.float32)
    return us_per_step(timed(lambda: rollout(packed), repeats)["median_s"], steps)


def equations(jaxpr: Jaxpr, *, with_fallback: bool) -> list:
    """The primitive equations of `jaxpr`, into sub-jaxprs; each `cond` by its larger or smaller branch."""
    found = []
    for equation in jaxpr.eqns:
        if equation.primitive.name == "cond":
            branches = [equations(branch, with_fallback=with_fallback) for branch in equation.params["branches"]]
            found += sorted(branches, key=len)[-1 if with_fallback else 0]
        elif equation.primitive.name == "custom_linear_solve":  # evaluating it runs its solve alone
            found += equations(equation.params["jaxprs"].solve, with_fallback=with_fallback)
        elif inner := [value for value in equation.params.values() if isinstance(value, Jaxpr)]:
            for sub in inner:  # jit, closed_call, custom_jvp_call, custom_vjp_call
                found += equations(sub, with_fallback=with_fallback)
        else:
            found.append(equation)
    return found


def cost_kind(equation) -> str:
    """The NumPy operation that prices `equation` (`COST_KIND`; a dot_general by whether it has batch axes)."""
    if equation.primitive.name == "dot_general":
        _, (batch_axes, _) = equation.params["dimension_numbers"]  # (contracting axes, batch axes)
        return BATCHED_MATMUL if batch_axes else "np.matmul"
    return COST_KIND.get(equation.primitive.name, "np.add")


def numpy_costs(rows: int, components: int, dim: int, repeats: int) -> dict[str, float]:
    """Microseconds of one NumPy operation of each cost kind, on (rows, K, D) float32 arrays, at best."""
    rng = np.random.default_rng(0)
    x, y = rng.standard_normal((2, rows, components, dim), dtype=np.float32)
    matrices = rng.standard_normal((rows, components, dim, dim), dtype=np.float32)
    mask = x > 0
    operations = {"np.add": lambda: np.add(x, y), "np.multiply": lambda: np.multiply(x, y),
                  "np.exp": lambda: np.exp(x), "np.where": lambda: np.where(mask, x, y),
                  "np.add.reduce": lambda: np.add.reduce(x, axis=-1), "reshape": lambda: x.reshape(rows, -1),
                  "np.matmul": lambda: np.matmul(x[:, 0], matrices[0, 0]),
                  "np.matmul batched": lambda: np.matmul(matrices, x[..., None]),
                  "np.einsum batched": lambda: np.einsum("nkij,nkj->nki", matrices, x)}
    # The fastest repeat, as timeit advises (on a shared machine the others time its neighbours too):
    # the estimate is the twin's best case.
    costs = {kind: 1e6 * min(timeit.repeat(operation, number=OPERATION_LOOPS, repeat=repeats)) / OPERATION_LOOPS
             for kind, operation in operations.items()}
    # A twin would spell a batched product the cheaper way.
    return {**costs, BATCHED_MATMUL: min(costs["np.matmul batched"], costs["np.einsum batched"])}


def the_step(task: Task, params, num_rollouts: int) -> tuple[Callable, tuple]:
    """The jitted step as the native engine runs it, and its arguments on start readings but the two flags."""
    readings = start_readings(task, num_rollouts)
    tank = jax.vmap(functools.partial(initial_tank, task))(readings)
    wrench = jnp.zeros((num_rollouts, task.dim), jnp.float32)
    step = jax.jit(functools.partial(batched_control_step, task, DEFAULT_LAYER, skip_unneeded_fallback=True))
    return step, (params, readings, wrench, tank)


def twin_estimate(task: Task, step: Callable, arguments: tuple, repeats: int) -> dict[str, Any]:
    """Design (a): the step's equations, the NumPy cost of each kind, and the twin's estimated cost."""
    params = arguments[0]
    jaxpr = jax.make_jaxpr(step)(*arguments, *MIDDLE_STEP).jaxpr
    common, fallback = (equations(jaxpr, with_fallback=with_fallback) for with_fallback in (False, True))
    arithmetic = [equation for equation in common if equation.primitive.name not in FREE_RESHAPES]
    costs = numpy_costs(params.sharpness.shape[0], params.sharpness.shape[1], task.dim, repeats)
    return {"equations": {"common_path": len(common), "with_fallback": len(fallback),
                          "common_path_arithmetic": len(arithmetic),
                          "with_fallback_arithmetic": sum(eq.primitive.name not in FREE_RESHAPES for eq in fallback)},
            "common_path_by_primitive": dict(collections.Counter(eq.primitive.name for eq in common).most_common()),
            "common_path_by_cost_kind": dict(collections.Counter(map(cost_kind, common)).most_common()),
            "priced_as_np_add_without_a_kind": sorted({eq.primitive.name for eq in common}
                                                      - {*COST_KIND, "dot_general"}),
            "numpy_us_per_operation": costs,
            "estimate_us_per_step": {"arithmetic": sum(costs[cost_kind(eq)] for eq in arithmetic),
                                     "every_equation": sum(costs[cost_kind(eq)] for eq in common)}}


def compiled_step_times(step: Callable, arguments: tuple, repeats: int) -> dict[str, Any]:
    """The jitted step alone on each path of `TANK_LEVELS`: called from Python and in one jitted scan."""
    params, readings, wrench, tank = arguments

    def loop(tank):  # each call's controls read back, as the engine reads them
        carried, acted = (wrench, tank), []
        for _ in range(STEP_CALLS):
            ctrl, *carried, record = step(params, readings, *carried, *MIDDLE_STEP)
            np.asarray(ctrl)
            acted.append(record.gate_acted)
        return acted

    @jax.jit
    def scan(params, readings, tank):
        def body(carried, t):
            # The readings and the parameters move at every step, so that nothing is hoisted out of
            # the loop: the engine computes it all at every call (half the step depends on params alone).
            moved = readings._replace(qpos=readings.qpos + DRIFT * t, qvel=readings.qvel + DRIFT * t)
            scaled = jax.tree.map(lambda leaf: leaf * (1 + DRIFT * t), params)
            _, *carried, record = step(scaled, moved, *carried, *MIDDLE_STEP)
            return tuple(carried), record.gate_acted

        return lax.scan(body, (wrench, tank), jnp.arange(STEP_CALLS, dtype=readings.qpos.dtype))[1]

    def on_path(level: float) -> dict[str, float]:
        filled = tank._replace(level=jnp.full_like(tank.level, level), capacity=jnp.full_like(tank.capacity, level))
        return {"in_a_loop_us_per_call": us_per_step(timed(lambda: loop(filled), repeats)["median_s"], STEP_CALLS),
                "in_a_scan_us_per_step": us_per_step(timed(lambda: scan(params, readings, filled), repeats)["median_s"],
                                                     STEP_CALLS),
                "loop_calls_whose_gate_acted": int(np.any(np.stack(loop(filled)), axis=1).sum()),
                "scan_steps_whose_gate_acted": int(np.any(scan(params, readings, filled), axis=1).sum())}

    outputs = jax.eval_shape(step, *arguments, *MIDDLE_STEP)
    return {"calls": STEP_CALLS, "arrays_in_and_out": len(jax.tree.leaves((arguments, MIDDLE_STEP, outputs))),
            **{path: on_path(level) for path, level in TANK_LEVELS.items()}}


def markdown(document: dict) -> str:
    twin, step = document["numpy_twin"], document["compiled_step"]
    count = twin["equations"]
    rows = [("the native loop (`native_loop`): Python loop over its compiled step", document["engine_us_per_step"],
             f"physics of {document['num_rollouts']} rollouts, packing, dispatch, the step"),
            ("(b) built: the native engine (`native`), one compiled program per rollout",
             document["compiled_engine_us_per_step"], "physics through its FFI kernel, readings, the step"),
            ("one dispatch round trip (trivial jitted function)", document["dispatch_us_per_call"],
             f"a NumPy {tuple(document['packed_inputs_shape'])} float32 array in, its result read back"),
            *((f"(b) one compiled call per rollout: {name}", us, "a scan step and its host call, no physics")
              for name, us in document["compiled_rollout_us_per_step"].items()),
            *((f"the jitted control step, called from Python, {path}", step[path]["in_a_loop_us_per_call"],
               f"batched_control_step, its {step['arrays_in_and_out']} arrays in and out, controls read back")
              for path in TANK_LEVELS),
            *((f"the jitted control step, in one scan, {path}", step[path]["in_a_scan_us_per_step"],
               "batched_control_step's computation alone (no dispatch)") for path in TANK_LEVELS),
            ("(a) NumPy twin, ESTIMATE: arithmetic", twin["estimate_us_per_step"]["arithmetic"],
             f"{count['common_path_arithmetic']} equations of the common path x NumPy's cost of their kind"),
            ("(a) NumPy twin, ESTIMATE: every equation", twin["estimate_us_per_step"]["every_equation"],
             f"{count['common_path']} equations of the common path, reshapes included")]
    lines = [f"Per-step dispatch, {document['task']}, {document['num_rollouts']} rollouts, "
             f"{document['control_steps']} control steps ({document['machine']['device']})", "",
             "| design | us per control step | what it includes |", "|---|---|---|"]
    lines += [f"| {design} | {us:.1f} | {includes} |" for design, us, includes in rows]
    lines += ["", f"The control step's equations: {count['common_path']} on the common path "
              f"({count['common_path_arithmetic']} without {', '.join(FREE_RESHAPES)}), "
              f"{count['with_fallback']} with the gate's fallback ({count['with_fallback_arithmetic']}). "
              "The twin's rows are estimates from measured per-operation costs, not a measured twin."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=TASK_NAMES, default="block_task2")
    parser.add_argument("--num-rollouts", type=positive_integer, default=15, help="the paper's N_s by default")
    parser.add_argument("--horizon", type=positive_integer, default=None, help="control steps; the task's by default")
    parser.add_argument("--repeats", type=positive_integer, default=5)
    parser.add_argument("--out", type=Path, default=Path("results/step_dispatch"))
    args = parser.parse_args(argv)
    configure_runtime()
    task = make_task(args.task)
    horizon = args.horizon or task.timing.horizon
    steps = horizon + 1
    params = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32),
                          policy_set(task, args.num_rollouts, LEARNED.get(task.name)))
    document: dict[str, Any] = {"task": task.name, "num_rollouts": args.num_rollouts, "control_steps": steps,
                                "repeats": args.repeats, "machine": machine()}
    document["engine_us_per_step"] = engine_rollout(task, "native_loop", params, args.num_rollouts, horizon,
                                                    args.repeats)
    print(f"the native loop: {document['engine_us_per_step']:.1f} us per control step", flush=True)
    document["compiled_engine_us_per_step"] = engine_rollout(task, "native", params, args.num_rollouts, horizon,
                                                             args.repeats)
    print(f"the native engine: {document['compiled_engine_us_per_step']:.1f} us per control step", flush=True)
    shape = document["packed_inputs_shape"] = (args.num_rollouts, packed_inputs_size(task))
    document["dispatch_us_per_call"] = dispatch_round_trip(shape, steps, args.repeats)
    print(f"a dispatch round trip on {shape}: {document['dispatch_us_per_call']:.1f} us", flush=True)
    document["compiled_rollout_us_per_step"] = {}
    for name, callback in CALLBACKS.items():
        document["compiled_rollout_us_per_step"][name] = compiled_rollout(callback, shape, steps, args.repeats)
        print(f"(b) a scan step with {name}: {document['compiled_rollout_us_per_step'][name]:.1f} us", flush=True)
    step, arguments = the_step(task, params, args.num_rollouts)
    twin = document["numpy_twin"] = twin_estimate(task, step, arguments, args.repeats)
    print(f"(a) the step's equations: {twin['equations']}; NumPy us per operation: "
          f"{ {kind: round(us, 2) for kind, us in twin['numpy_us_per_operation'].items()} }", flush=True)
    print(f"(a) the NumPy twin, estimated: {twin['estimate_us_per_step']} us per step", flush=True)
    document["compiled_step"] = compiled_step_times(step, arguments, args.repeats)
    for path in TANK_LEVELS:
        print(f"the jitted step, {path}: {document['compiled_step'][path]}", flush=True)
    write_outputs(args.out, "step_dispatch", document, markdown(document))


if __name__ == "__main__":
    main()
