"""The peg's collision geometry: what the 16-sided prism mesh costs against primitives.

    python -m benchmarks.peg_geometry --batch 64 --out results/peg_geometry          # this CPU
    python -m benchmarks.peg_geometry --engine warp --batch 32768 --out results/gpu/peg_geometry

The peg task collides a 32-vertex prism mesh (`assets/arm7.xml`: MJX has no cylinder-box
collision) with the four walls and the table. For each geometry of the peg, all 24 mm in radius
or half-width and 50 mm long:

- `prism`: the task's mesh;
- `cylinder`: MuJoCo's cylinder primitive, the paper's peg (not on MJX, which cannot collide it
  with a box: a skipped row);
- `box`: a 48 mm square section, box-box collision (the hole is square, so at zero yaw the
  clearance is the prism's);
- `no_contacts`: contacts disabled, the bound on what any cheaper collision could give;

this measures, on `--engine` at `--batch` rollouts (the policy set of `benchmarks.throughput`:
half the task's initial search distribution, half the fixture checkpoint's learned policies):
physics steps/s (median of `--repeats` after a first call), success, diverged rollouts and the
success agreement with the prism on the same policies; the scripted contact policies of the
task's tests (`PegInHole.axis_spring_damper`: two laterally stiff springs that insert and an
isotropic one that lands on the rim) on the same engine, with whether each still does; and
MuJoCo's timers for those scripted rollouts on one MjData on the host (microseconds per physics
step, and the share of it in collision).

Writes `peg_geometry.json` (with the device and versions) and `peg_geometry.md` to `--out`.
"""

import argparse
import copy
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from benchmarks.throughput import (
    ENGINES,
    LEARNED,
    float64_member,
    measure_engine,
    numpy_command,
    policy_set,
    positive_integer,
)
from benchmarks.training_runs import machine, write_outputs
from imogic_jax.rollout import Layer, make_rollout
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks.base import readings_from_mjdata
from imogic_jax.tasks.peg import ASSET, PegInHole

GEOMETRIES = ("prism", "cylinder", "box", "no_contacts")
# The scripted springs of tests/tasks/test_peg.py: (translation N/m, rotation N m/rad), inserts?
SCRIPTED = {"lateral_1000": ((1000.0, 1000.0, 50.0), 20.0, True),
            "lateral_2000": ((2000.0, 2000.0, 100.0), 20.0, True),
            "isotropic_1000": ((1000.0, 1000.0, 1000.0), 20.0, False)}
# The primitives (MuJoCo type, size) of the same extent as the prism: radius or half-width 24 mm, 50 mm long.
_PRIMITIVES = {"cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, [0.024, 0.025, 0.0]),
             "box": (mujoco.mjtGeom.mjGEOM_BOX, [0.024, 0.024, 0.025])}


def peg_variant(task: PegInHole, geometry: str) -> PegInHole:
    """`task` with its peg's collision geometry replaced (the prism: `task` itself)."""
    if geometry == "prism":
        return task
    if geometry == "no_contacts":
        return PegInHole(timestep=float(task.model.opt.timestep), contacts=False)
    spec = mujoco.MjSpec.from_file(str(ASSET))
    peg = spec.geom("peg")
    peg.type, peg.size = _PRIMITIVES[geometry]
    peg.meshname = ""  # else MuJoCo fits the primitive to the mesh's inertia
    variant = copy.copy(task)
    variant.model = spec.compile()
    variant.model.opt.timestep = task.model.opt.timestep
    return variant


def scripted_params(task: PegInHole):
    """The scripted spring-dampers stacked along a batch axis (K = 0)."""
    members = [task.axis_spring_damper(translation, rotation) for translation, rotation, _ in SCRIPTED.values()]
    return type(members[0])(*(np.stack(leaves) for leaves in zip(*members, strict=True)))


def scripted_outcomes(task: PegInHole, engine: str) -> dict[str, bool]:
    """Whether each scripted policy inserts, on `engine`."""
    rollout = make_rollout(task, backend=engine, num_rollouts=len(SCRIPTED), horizon=task.timing.horizon,
                           layer=Layer.from_mode("tank"))
    result = rollout(scripted_params(task), np.tile(task.initial_qpos(), (len(SCRIPTED), 1)))
    return dict(zip(SCRIPTED, (bool(value) for value in np.asarray(result.success)), strict=True))


def step_timers(task: PegInHole, passes: int = 3) -> dict[str, float]:
    """MuJoCo's timers over the scripted rollouts on one MjData: us per step, collision share.

    From the fastest of `passes` passes: the host's noise only adds time.
    """
    model, data = task.model, mujoco.MjData(task.model)
    params = scripted_params(task)
    fastest = {"step_us": np.inf, "collision_share": np.nan}
    mujoco.set_mjcb_time(lambda: time.perf_counter() * 1e6)
    try:
        for _ in range(passes):
            step_us = collision_us = steps = 0
            for index in range(len(SCRIPTED)):
                member = float64_member(params, index)
                mujoco.mj_resetData(model, data)  # also zeroes the timers
                data.qpos[:] = task.initial_qpos()
                for _ in range(task.timing.horizon):
                    data.ctrl[:] = numpy_command(task, member, readings_from_mjdata(model, data, task.site_id))
                    mujoco.mj_step(model, data, nstep=task.timing.num_substeps)
                step_us += data.timer[mujoco.mjtTimer.mjTIMER_STEP].duration
                collision_us += data.timer[mujoco.mjtTimer.mjTIMER_POS_COLLISION].duration
                steps += data.timer[mujoco.mjtTimer.mjTIMER_STEP].number
            if step_us / steps < fastest["step_us"]:
                fastest = {"step_us": step_us / steps, "collision_share": collision_us / step_us}
    finally:
        mujoco.set_mjcb_time(None)
    return fastest


def measure(engine: str, batch: int, repeats: int, log=print) -> list[dict[str, Any]]:
    """A row per geometry."""
    task = PegInHole()
    params = policy_set(task, batch, LEARNED["peg_in_hole"])
    rows, reference = [], None
    for geometry in GEOMETRIES:
        variant = peg_variant(task, geometry)
        row: dict[str, Any] = {"geometry": geometry, "engine": engine, "batch": batch}
        try:
            measured, success = measure_engine(variant, engine, "task", batch, params, repeats,
                                               task.timing.horizon)
        except NotImplementedError as error:  # MJX: no collision function for the pair
            row["skipped"] = f"{engine} cannot collide this geometry: {error}"
            rows.append(row)
            log(f"{geometry}: skipped ({row['skipped']})")
            continue
        if reference is None:
            reference = success
        row |= {"physics_steps_per_second": measured.physics_steps_per_second, "rollout_s": measured.rollout_s,
                "first_call_s": measured.first_call_s, "success_rate": measured.success_rate,
                "diverged": measured.diverged, "agreement_with_prism": float(np.mean(success == reference)),
                "scripted": scripted_outcomes(variant, engine), **step_timers(variant)}
        row["scripted_as_tests"] = all(row["scripted"][name] == inserts for name, (_, _, inserts) in SCRIPTED.items())
        rows.append(row)
        log(f"{geometry}: {row['physics_steps_per_second']:.3g} physics steps/s, success {row['success_rate']:.2f},"
            f" agreement {row['agreement_with_prism']:.3f}, scripted as the tests: {row['scripted_as_tests']},"
            f" host step {row['step_us']:.1f} us ({100 * row['collision_share']:.0f}% collision)")
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table."""
    lines = ["| geometry | engine | batch | physics steps/s | vs prism | success | diverged | agreement with prism "
             "| scripted as the tests | host us per step | collision share (host) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    prism = next((row for row in rows if row["geometry"] == "prism" and "skipped" not in row), None)
    for row in rows:
        head = f"| {row['geometry']} | {row['engine']} | {row['batch']} "
        if "skipped" in row:
            lines.append(head + f"| skipped: {row['skipped']} |" + " |" * 7)
            continue
        ratio = row["physics_steps_per_second"] / prism["physics_steps_per_second"] if prism else float("nan")
        lines.append(head + f"| {row['physics_steps_per_second']:.3g} | {ratio:.2f}x | {row['success_rate']:.2f} "
                     f"| {row['diverged']} | {row['agreement_with_prism']:.3f} | {row['scripted_as_tests']} "
                     f"| {row['step_us']:.1f} | {100 * row['collision_share']:.0f}% |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Parses the arguments, measures, writes the JSON and the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=ENGINES, default="native")
    parser.add_argument("--batch", type=positive_integer, default=64)
    parser.add_argument("--repeats", type=positive_integer, default=3)
    parser.add_argument("--out", type=Path, default=Path("results/peg_geometry"))
    args = parser.parse_args(argv)
    configure_runtime()
    document = machine() | {"rows": measure(args.engine, args.batch, args.repeats,
                                            log=lambda text: print(text, flush=True))}
    write_outputs(args.out, "peg_geometry", document, f"Device: {document['device']}\n\n{markdown(document['rows'])}")


if __name__ == "__main__":
    main()
