"""Throughput of the rollout engines against MuJoCo loops written by hand, on this machine.

    python -m benchmarks.throughput --quick                       # a smoke test (CI), under a minute
    python -m benchmarks.throughput --out results/throughput      # BENCHMARKS.md's CPU table
    python -m benchmarks.throughput --engines native mjx --solver project fast --batch 15 1024 16384
                                                                  # on a GPU machine

For each task (`--tasks`), engine (`--engines`: the project's `native`, `mjx` and `warp` engines) or
baseline (`--baselines`: `mj_step`, one MjData stepped rollout after rollout, and `batch`, one
`mujoco.batch.Batch` over the population; both with the policy evaluated in NumPy through the
library's own functions, `task.observe`, `policy.wrench` and `task.command`, per simulation and
without the passivity layer, the way a user would write the loop), and batch size (`--batch`):

- physics steps per second of one rollout of the whole batch, with the passivity layer on
  (`--passivity tank`, the default) or the observer only (`off`), (the median of `--repeats` runs,
  after a first call that compiles, timed apart), `block_until_ready` included;
- seconds per ES iteration (ask + rollouts + tell, the training loop's `Trainer.step`) for
  the engines;
- the outcomes (success rate, diverged rollouts) and, for every engine and solver setting other
  than the native engine with the task's own settings, the fraction of rollouts whose success
  agrees with it (the same sampled policies);
- peak memory: the process's resident set (host) and the device's peak bytes in use where the
  device reports them, both the process's peak so far (so the column only grows row by row).

`--solver` runs MJX and MuJoCo Warp under other constraint-solver settings (`SOLVERS`: `task` is what training
uses, `Task.mjx_solver` over the MJCF's; `project` the MJCF's alone; `fast` cuts Newton's
iterations and line search and uses pyramidal cones; `half` and `quarter` cut them to 10 / 25 and
5 / 12 and keep the MJCF's cone). The native engine always runs the MJCF's. The policies: half
of each batch from the task's initial search distribution (the first iteration's population of a
training run with the task's settings, certified for the hold), half cycling through the learned
policies of a training run (`--policies`; by default the test fixtures' block Task 2 and peg
checkpoints), so that contact and success are part of what the engines must agree on.
Baselines above `BASELINE_MAX_BATCH` simulations and the MJX engine on a CPU above
`MJX_CPU_MAX_BATCH` are reported as skipped rows (they would take minutes per point).

Writes `throughput.json` (every row, the device, core count and library versions),
`throughput.md` (the table, with each row's ratio to the `batch` baseline of the same task and
batch size measured in the same run) and `throughput.png` (steps/s and seconds per iteration
against batch size) to `--out`.
"""

import argparse
import copy
import dataclasses
import json
import os
import resource
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import mujoco
import mujoco.batch
import numpy as np

from imogic_jax import policy, search
from imogic_jax.deployment import find_latest_meta, load_policy
from imogic_jax.initialization import hold_spec, initial_search_state
from imogic_jax.rollout import BACKENDS, PASSIVITY_MODES, Layer, make_rollout
from imogic_jax.rollout.readings import BatchReader
from imogic_jax.runtime import configure_runtime
from imogic_jax.tasks import TASK_NAMES, Task, make_task
from imogic_jax.tasks.base import Readings, readings_from_mjdata
from imogic_jax.training.records import device_description, versions

ENGINES = tuple(name for name in BACKENDS if name != "auto")
BASELINES = ("mj_step", "batch")
# MJX's constraint-solver settings: the task's (`Task.mjx_solver`, what training uses), the MJCF's
# alone, a cut to 4 Newton and 8 line-search iterations with pyramidal cones, and two cuts that keep the cone.
SOLVERS = {"task": None, "project": {}, "fast": {"iterations": 4, "ls_iterations": 8, "cone": "pyramidal"},
           "half": {"iterations": 10, "ls_iterations": 25}, "quarter": {"iterations": 5, "ls_iterations": 12}}
BASELINE_MAX_BATCH = 1024  # a per-simulation Python loop: minutes per point beyond this
MJX_CPU_MAX_BATCH = 64  # MJX on a CPU runs some 5e3 physics steps/s
WARP_CPU_MAX_BATCH = 8  # MuJoCo Warp's CPU kernels run some 1e3 physics steps/s
SOLVED_ENGINES = ("mjx", "warp")  # the engines that take `--solver`
FIXTURES = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "checkpoints"
LEARNED = {name: FIXTURES / name for name in ("block_task2", "peg_in_hole")}  # tests/fixtures/checkpoints/README.md
QUICK = {"tasks": ["block_task2"], "batch": [4], "repeats": 1, "horizon": 20}


@dataclasses.dataclass
class Row:
    """One measurement (or a skipped one, with the reason)."""

    task: str
    engine: str  # an engine of ENGINES or a baseline of BASELINES
    solver: str
    batch: int
    passivity: str = "tank"  # the engines' layer (`imogic_jax.rollout.PASSIVITY_MODES`); baselines: none
    physics_steps_per_second: float | None = None
    rollout_s: float | None = None  # the median over the repeats
    first_call_s: float | None = None  # the first call: compilation (engines) or warm-up
    iteration_s: float | None = None  # ask + rollouts + tell, median (engines)
    success_rate: float | None = None
    diverged: int | None = None
    success_agreement: float | None = None  # with the native engine, task settings, same policies
    peak_host_mb: float | None = None  # the process's peak so far (resident set): it only grows row by row
    peak_device_mb: float | None = None  # the device's peak bytes in use so far, where it reports them
    skipped: str | None = None


def variant(task: Task, solver: str) -> Task:
    """The task with MJX's solver settings `SOLVERS[solver]` (the task itself for `task`)."""
    settings = SOLVERS[solver]
    if settings is None:
        return task
    copied = copy.copy(task)
    copied.mjx_solver = settings
    return copied


def training_config(task: Task, batch: int, backend: str):
    """The training CLI's configuration for `task` with a population of `batch`."""
    from imogic_jax.cli.train import compose_config

    elites = max(1, round(batch / 3))  # the paper's 15 samples and 5 elites
    return compose_config(f"task={task.name}", f"num_samples={batch}", f"num_elites={min(elites, batch - 1)}",
                          f"backend={backend}", "video=false", "figures=false")


def learned_policies(run_dir: Path) -> policy.IMogicParams:
    """A training run's learned policies: its mean, its best elite and its last population (stacked)."""
    meta = find_latest_meta(run_dir)
    which: list[str | int] = ["mean", "best_elite", *range(len(meta.get("population") or []))]
    members = [load_policy(run_dir, which=name, dtype=np.float32)[0] for name in which]
    return policy.IMogicParams(*(np.stack(leaves) for leaves in zip(*members, strict=True)))


def policy_set(task: Task, batch: int, learned: Path | None):
    """What the engines roll out: the initial distribution's samples, half of them learned policies.

    With a run directory `learned`, the second half of the batch cycles through its learned
    policies (`learned_policies`): rollouts that reach the goal through contact next to ones
    that explore, so that the success agreement between engines means something.
    """
    explore = first_population(task, batch)
    if learned is None or batch < 2:
        return explore
    stored = learned_policies(learned)
    count = batch // 2
    picks = np.arange(count) % int(stored.sharpness.shape[0])
    return policy.IMogicParams(*(np.concatenate([first[: batch - count], second[picks]])
                                 for first, second in zip(explore, stored, strict=True)))


def first_population(task: Task, batch: int):
    """`batch` parameter sets of the task's initial search distribution (NumPy leaves).

    The task's settings (`conf/task/`), certified for the hold: what the first iteration of a
    training run rolls out.
    """
    from imogic_jax.cli.train import compose_config

    settings = compose_config(f"task={task.name}")
    config = search.SearchConfig(num_components=settings.K, dim=task.dim, num_samples=max(batch, 2), num_elites=1,
                                 block_diagonal=task.dim == 6)
    spec = hold_spec(task, margin=settings.hold_margin)
    state = initial_search_state(task, config, init=settings.init, stiffness=settings.init_stiffness,
                                 rotation_stiffness=settings.init_rotation_stiffness, hold=spec)
    population, _ = search.ask(jax.random.PRNGKey(0), state, search.make_params(hold=spec))
    return jax.tree.map(lambda leaf: np.asarray(leaf[:batch]), population)


def _median_time(call: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times, result = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        result = jax.block_until_ready(call())
        times.append(time.perf_counter() - started)
    return statistics.median(times), result


def _peaks() -> tuple[float, float | None]:
    host = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    stats = jax.devices()[0].memory_stats() if jax.default_backend() != "cpu" else None
    device = stats.get("peak_bytes_in_use") / 2**20 if stats and "peak_bytes_in_use" in stats else None
    return host, device


def measure_engine(task: Task, engine: str, solver: str, batch: int, params, repeats: int, horizon: int,
                   passivity: str = "tank") -> tuple[Row, np.ndarray]:
    """Rollouts of the engine on `params`; the row and the per-rollout success."""
    row = Row(task.name, engine, solver, batch, passivity)
    run_task = variant(task, solver)
    rollout = make_rollout(run_task, backend=engine, num_rollouts=batch, horizon=horizon,
                           layer=Layer.from_mode(passivity))
    starts = np.tile(task.initial_qpos(), (batch, 1))
    started = time.perf_counter()
    jax.block_until_ready(rollout(params, starts))
    row.first_call_s = time.perf_counter() - started
    row.rollout_s, result = _median_time(lambda: rollout(params, starts), repeats)
    row.physics_steps_per_second = batch * horizon * task.timing.num_substeps / row.rollout_s
    success = np.asarray(result.success)
    row.success_rate, row.diverged = float(success.mean()), int(np.sum(np.asarray(result.diverged)))
    row.peak_host_mb, row.peak_device_mb = _peaks()
    return row, success


def measure_iteration(task: Task, engine: str, batch: int, repeats: int) -> float:
    """Median seconds of one ES iteration (`Trainer.step`: ask, rollouts, tell), after one that compiles."""
    from imogic_jax.training.trainer import Trainer

    with tempfile.TemporaryDirectory() as directory:
        trainer = Trainer(training_config(task, batch, engine), Path(directory), log=lambda _line: None)
        try:
            state = trainer.fresh_state()
            state = trainer.step(state, 0)[0]
            times = []
            for iteration in range(1, repeats + 1):
                started = time.perf_counter()
                state, _, rollouts, _ = trainer.step(state, iteration)
                jax.block_until_ready(rollouts)
                times.append(time.perf_counter() - started)
        finally:
            trainer.close()
    return statistics.median(times)


def numpy_command(task: Task, params: policy.IMogicParams, readings: Readings) -> np.ndarray:
    """The controls of one simulation: the policy's wrench through the task's maps, in NumPy."""
    observation = task.observe(readings)
    return np.asarray(task.command(readings, observation, policy.wrench(params, observation.s, observation.sd)))


def float64_member(params: policy.IMogicParams, index: int) -> policy.IMogicParams:
    return policy.IMogicParams(*(np.asarray(leaf[index], np.float64) for leaf in params))


def mj_step_rollouts(task: Task, params, batch: int, horizon: int) -> None:
    """Rollout after rollout on one MjData."""
    model, substeps = task.model, task.timing.num_substeps
    data = mujoco.MjData(model)
    start = task.initial_qpos()
    for index in range(batch):
        member = float64_member(params, index)
        mujoco.mj_resetData(model, data)
        data.qpos[:] = start
        for _ in range(horizon):
            data.ctrl[:] = numpy_command(task, member, readings_from_mjdata(model, data, task.site_id))
            mujoco.mj_step(model, data, nstep=substeps)


def batch_rollouts(task: Task, params, batch: int, horizon: int) -> None:
    """All rollouts at once on a `mujoco.batch.Batch` (every core), the policy per simulation."""
    model, substeps = task.model, task.timing.num_substeps
    simulations = mujoco.batch.Batch(model, nsim=batch, nthread=os.cpu_count())
    reader = BatchReader(model, simulations, task.site_id, task.body_id)
    qpos, ctrl = simulations.bind("qpos"), simulations.bind("ctrl")
    members = [float64_member(params, index) for index in range(batch)]
    simulations.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
    qpos[:] = task.initial_qpos()
    simulations.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
    for _ in range(horizon):
        readings = reader()
        ctrl[:] = np.stack([numpy_command(task, member, Readings(*(field[index] for field in readings)))
                            for index, member in enumerate(members)])
        simulations.step(nstep=substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)


def measure_baseline(task: Task, name: str, batch: int, params, repeats: int, horizon: int) -> Row:
    """One of the hand-written loops."""
    row = Row(task.name, name, "task", batch, "none")
    loop = mj_step_rollouts if name == "mj_step" else batch_rollouts
    started = time.perf_counter()
    loop(task, params, batch, horizon)
    row.first_call_s = time.perf_counter() - started
    row.rollout_s, _ = _median_time(lambda: loop(task, params, batch, horizon), repeats)
    row.physics_steps_per_second = batch * horizon * task.timing.num_substeps / row.rollout_s
    row.peak_host_mb, row.peak_device_mb = _peaks()
    return row


def skip_reason(engine: str, batch: int) -> str | None:
    """Why a point is not measured on this machine (None: it is)."""
    on_cpu = jax.default_backend() == "cpu"
    if engine in BASELINES and batch > BASELINE_MAX_BATCH:
        return f"baselines are measured up to {BASELINE_MAX_BATCH} simulations (a per-simulation Python loop)"
    if engine == "mjx" and on_cpu and batch > MJX_CPU_MAX_BATCH:
        return f"MJX on a CPU is measured up to {MJX_CPU_MAX_BATCH} rollouts (about 5e3 physics steps/s)"
    if engine == "warp":
        from imogic_jax.rollout.warp_engine import warp_available

        reason = warp_available()
        if reason is not None:
            return reason
        if on_cpu and batch > WARP_CPU_MAX_BATCH:
            return f"MuJoCo Warp on a CPU is measured up to {WARP_CPU_MAX_BATCH} rollouts (about 1e3 physics steps/s)"
    return None


def run(tasks: list[str], engines: list[str], baselines: list[str], batches: list[int], solvers: list[str], *,
        repeats: int, horizon: int | None, iterations: bool, passivity: tuple[str, ...] = ("tank",),
        learned: dict[str, Path] | None = None, log: Callable[[str], None] = print) -> list[Row]:
    """Every measurement; a progress line per row."""
    rows = []
    for name in tasks:
        task = make_task(name)
        steps = task.timing.horizon if horizon is None else horizon
        for batch in batches:
            params = policy_set(task, batch, (learned or {}).get(name))
            reference: dict[str, np.ndarray] = {}  # the native engine's successes, per layer mode
            for engine in sorted(engines, key=lambda name: name != "native"):  # the reference first
                for solver in (solvers if engine in SOLVED_ENGINES else ["task"]):
                    for mode in passivity:
                        reason = skip_reason(engine, batch)
                        if reason is not None:
                            rows.append(Row(name, engine, solver, batch, mode, skipped=reason))
                            log(f"{name} {engine} {solver} batch {batch}: skipped ({reason})")
                            continue
                        row, success = measure_engine(task, engine, solver, batch, params, repeats, steps, mode)
                        if engine == "native":
                            reference[mode] = success
                        elif mode in reference:
                            row.success_agreement = float(np.mean(success == reference[mode]))
                        if iterations and solver == "task" and mode == "tank" and horizon is None and batch > 1:
                            row.iteration_s = measure_iteration(task, engine, batch, repeats)
                        rows.append(row)
                        log(line(row))
            for baseline in baselines:
                reason = skip_reason(baseline, batch)
                if reason is not None:
                    rows.append(Row(name, baseline, "task", batch, skipped=reason))
                    log(f"{name} {baseline} batch {batch}: skipped ({reason})")
                    continue
                rows.append(measure_baseline(task, baseline, batch, params, repeats, steps))
                log(line(rows[-1]))
    return rows


def line(row: Row) -> str:
    """A progress line."""
    iteration = "" if row.iteration_s is None else f", {row.iteration_s:.3f} s per ES iteration"
    agreement = "" if row.success_agreement is None else f", success agreement {row.success_agreement:.3f}"
    return (f"{row.task} {row.engine} {row.solver} layer {row.passivity} batch {row.batch}: "
            f"{row.physics_steps_per_second:.3g} physics "
            f"steps/s ({row.rollout_s:.3f} s a rollout, first call {row.first_call_s:.1f} s{iteration}{agreement})")


def _format(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def markdown(rows: list[Row]) -> str:
    """The table, with each row's ratio to the `batch` baseline of its task and batch size."""
    baseline = {(row.task, row.batch): row.physics_steps_per_second for row in rows
                if row.engine == "batch" and row.physics_steps_per_second}
    lines = ["| task | engine | solver | layer | batch | physics steps/s | vs mujoco.batch | s per rollout | "
             "first call [s] | s per ES iteration | success | diverged | agreement with native | "
             "process peak so far, host / device [MB] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        if row.skipped:
            lines.append(f"| {row.task} | {row.engine} | {row.solver} | {row.passivity} | {row.batch} | skipped: "
                         f"{row.skipped} | | | | | | | | |")
            continue
        reference = baseline.get((row.task, row.batch))
        ratio = f"{row.physics_steps_per_second / reference:.2f}x" if reference else "-"
        lines.append(
            f"| {row.task} | {row.engine} | {row.solver} | {row.passivity} | {row.batch} | "
            f"{row.physics_steps_per_second:.3g} | {ratio} | "
            f"{row.rollout_s:.3f} | {row.first_call_s:.1f} | {_format(row.iteration_s, '.3f')} | "
            f"{_format(row.success_rate, '.2f')} | {_format(row.diverged, 'd')} | "
            f"{_format(row.success_agreement, '.3f')} | {row.peak_host_mb:.0f} / "
            f"{_format(row.peak_device_mb, '.0f')} |")
    return "\n".join(lines)


def plot(rows: list[Row], path: Path, title: str) -> None:
    """Physics steps/s and seconds per ES iteration against batch size, per task and engine."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = [row for row in rows if not row.skipped]
    figure, (rate_axis, iteration_axis) = plt.subplots(1, 2, figsize=(11, 4.2))
    for index, key in enumerate(sorted({(row.task, row.engine, row.solver, row.passivity) for row in measured})):
        points = sorted((row.batch, row.physics_steps_per_second, row.iteration_s) for row in measured
                        if (row.task, row.engine, row.solver, row.passivity) == key)
        label = " ".join(part for part in key if part not in ("task", "tank", "none"))
        style = {"marker": "o", "label": label, "color": f"C{index % 10}", "linestyle": "-" if index < 10 else "--"}
        rate_axis.plot([p[0] for p in points], [p[1] for p in points], **style)
        timed = [p for p in points if p[2] is not None]
        if timed:
            iteration_axis.plot([p[0] for p in timed], [p[2] for p in timed], **style)
    rate_axis.set(xscale="log", yscale="log", xlabel="rollouts in the batch", ylabel="physics steps/s")
    iteration_axis.set(xscale="log", yscale="log", xlabel="population (rollouts per iteration)",
                       ylabel="s per ES iteration (ask + rollouts + tell)")
    for axis in (rate_axis, iteration_axis):
        axis.grid(True, which="both", alpha=0.3)
    rate_axis.legend(fontsize=7)
    if iteration_axis.lines:
        iteration_axis.legend(fontsize=7)
    figure.suptitle(title, fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def positive_integer(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _learned(pairs: list[str], parser: argparse.ArgumentParser) -> dict[str, Path]:
    learned = {}
    for pair in pairs:
        name, _, path = pair.partition("=")
        if name not in TASK_NAMES or not Path(path).is_dir():
            parser.error(f"--policies {pair!r} is not allowed; allowed: TASK=RUN_DIR with a task among {TASK_NAMES} "
                         "and an existing run directory")
        learned[name] = Path(path)
    return learned


def main(argv: list[str] | None = None) -> None:
    """Parses the arguments, measures, writes the JSON, the table and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", choices=TASK_NAMES, default=["block_task2", "peg_in_hole"])
    parser.add_argument("--engines", nargs="+", choices=ENGINES, default=list(ENGINES))
    parser.add_argument("--baselines", nargs="*", choices=BASELINES, default=list(BASELINES))
    parser.add_argument("--batch", nargs="+", type=positive_integer, default=[15, 64, 256, 1024])
    parser.add_argument("--solver", nargs="+", choices=tuple(SOLVERS), default=["task"],
                        help="MJX's and Warp's constraint-solver settings (the native engine keeps the MJCF's)")
    parser.add_argument("--policies", nargs="*", default=[f"{name}={path}" for name, path in LEARNED.items()],
                        metavar="TASK=RUN_DIR",
                        help="a training run whose learned policies fill half of each batch (default: the test "
                             "fixtures' checkpoints); none: only the initial distribution")
    parser.add_argument("--passivity", nargs="+", choices=PASSIVITY_MODES, default=["tank"],
                        help="the engines' passivity layer: the gate on (tank) or the observer only (off)")
    parser.add_argument("--repeats", type=positive_integer, default=3)
    parser.add_argument("--no-iterations", dest="iterations", action="store_false",
                        help="skip the seconds per ES iteration")
    parser.add_argument("--quick", action="store_true",
                        help=f"a smoke test: {QUICK['tasks']}, batch {QUICK['batch']}, {QUICK['horizon']} control "
                             "steps, one repeat, no ES iterations")
    parser.add_argument("--out", type=Path, default=Path("results/throughput"))
    args = parser.parse_args(argv)
    configure_runtime()
    horizon = None
    if args.quick:
        args.tasks, args.batch, args.repeats, horizon = QUICK["tasks"], QUICK["batch"], QUICK["repeats"], \
            QUICK["horizon"]
        args.iterations = False
    device = f"{device_description()}, {os.cpu_count()} CPU cores"
    print(f"device: {device}; versions: {versions()}", flush=True)
    rows = run(args.tasks, args.engines, args.baselines, args.batch, args.solver, repeats=args.repeats,
               horizon=horizon, iterations=args.iterations, passivity=tuple(args.passivity),
               learned=_learned(args.policies, parser), log=lambda text: print(text, flush=True))
    args.out.mkdir(parents=True, exist_ok=True)
    document = {"device": device, "cpu_count": os.cpu_count(), "versions": versions(),
                "date": time.strftime("%Y-%m-%d"), "quick": args.quick, "rows": [dataclasses.asdict(r) for r in rows]}
    (args.out / "throughput.json").write_text(json.dumps(document, indent=1))
    table = markdown(rows)
    (args.out / "throughput.md").write_text(f"Device: {device}\n\n{table}\n")
    plot(rows, args.out / "throughput.png", device)
    print(table)


if __name__ == "__main__":
    main()
