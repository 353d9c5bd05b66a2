"""The benchmarks' smoke tests (CI): throughput's `--quick` measures every engine and baseline and
writes its JSON, table and figure; bad arguments fail with a clear message; the peg's geometry
variants; the sweep's phases and their trace. Their numbers belong in BENCHMARKS.md, not in tests."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def test_the_quick_run_measures_every_engine_and_baseline_and_writes_its_outputs(tmp_path):
    result = subprocess.run([sys.executable, "-m", "benchmarks.throughput", "--quick", "--out", str(tmp_path)],
                            cwd=REPO, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    document = json.loads((tmp_path / "throughput.json").read_text())
    assert document["quick"] and document["cpu_count"] >= 1 and "jax" in document["versions"]
    rows = {row["engine"]: row for row in document["rows"]}
    assert set(rows) == {"native", "native_loop", "mjx", "warp", "mj_step", "batch"}
    for row in rows.values():
        assert row["skipped"] is None and row["physics_steps_per_second"] > 0 and row["peak_host_mb"] > 0
    for engine in ("native_loop", "mjx", "warp"):  # against the native engine, same policies
        assert 0.0 <= rows[engine]["success_agreement"] <= 1.0
    table = (tmp_path / "throughput.md").read_text()
    assert "| block_task2 | batch | task | none | 4 |" in table and "1.00x" in table
    assert (tmp_path / "throughput.png").stat().st_size > 0


def refused(main, arguments: list[str], capsys) -> str:
    """What `main(arguments)` wrote to stderr as it stopped with argparse's usage error (exit 2)."""
    with pytest.raises(SystemExit) as stopped:
        main(arguments)
    assert stopped.value.code == 2
    return capsys.readouterr().err


def test_bad_arguments_name_what_is_allowed(capsys):
    from benchmarks import throughput

    for arguments, message in ((["--batch", "0"], "must be an integer >= 1, got 0"),
                               (["--tasks", "block_task9"], "invalid choice: 'block_task9'"),
                               (["--engines", "jax"], "invalid choice: 'jax'")):
        assert message in refused(throughput.main, arguments, capsys)


def test_the_peg_geometry_variants_change_only_the_peg():
    import mujoco

    from benchmarks.peg_geometry import GEOMETRIES, peg_variant
    from imogic_jax.tasks.peg import PegInHole

    task = PegInHole()
    variants = {geometry: peg_variant(task, geometry) for geometry in GEOMETRIES}
    assert variants["prism"] is task
    peg = task.model.geom("peg").id
    for geometry, kind, size in (("cylinder", mujoco.mjtGeom.mjGEOM_CYLINDER, [0.024, 0.025]),
                                 ("box", mujoco.mjtGeom.mjGEOM_BOX, [0.024, 0.024, 0.025])):
        model = variants[geometry].model
        assert model.geom_type[peg] == kind and np.allclose(model.geom_size[peg][: len(size)], size)
        assert np.allclose(model.geom_pos[peg], task.model.geom_pos[peg])
        assert model.opt.timestep == task.model.opt.timestep
        others = np.arange(task.model.ngeom) != peg
        assert np.array_equal(model.geom_type[others], task.model.geom_type[others])
        assert task.model.geom_type[peg] == mujoco.mjtGeom.mjGEOM_MESH  # the task's own model is untouched
    assert variants["no_contacts"].model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert not task.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT


def test_the_sweep_phases_run_the_trainers_own_ask_guards_and_tell_and_their_trace_splits_by_phase(
        tmp_path, capsys):
    from benchmarks import trace_summary
    from benchmarks.sweep_scale import PHASES, by_phase

    phases = by_phase("block_task2", "native", num_seeds=1, iterations=1, trace_dir=tmp_path / "trace")
    assert set(phases) == set(PHASES) and all(seconds > 0 for seconds in phases.values())
    trace_summary.main([str(tmp_path / "trace"), "--top", "3", "--json", str(tmp_path / "phases.json")])
    split = json.loads((tmp_path / "phases.json").read_text())
    assert list(split) == list(PHASES)
    for phase in ("ask", "guards", "rollouts", "tell"):  # XLA's operations ran in these windows
        assert sum(us for _count, us in split[phase]["operations"].values()) > 0
    # The guards' window holds the certificate's eigenvalue calls (LAPACK on a CPU), and the
    # rollouts' window one run of the control step per state (T + 1 = 201 for block Task 2).
    assert any(name.startswith("eigh") for name in split["guards"]["operations"])
    assert 201 in {count for count, _us in split["rollouts"]["operations"].values()}
    assert "### rollouts:" in capsys.readouterr().out


def test_the_trace_summary_names_a_directory_without_a_trace(tmp_path):
    result = subprocess.run([sys.executable, "-m", "benchmarks.trace_summary", str(tmp_path)], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "no perfetto_trace.json.gz below" in result.stderr, result.stderr


def test_the_sampler_parts_are_timed_with_either_way_of_the_certificates_linear_algebra(tmp_path):
    from benchmarks import sampler_parts
    from imogic_jax import small_cholesky

    sampler_parts.main(["--num-seeds", "1", "--repeats", "1", "--out", str(tmp_path)])
    document = json.loads((tmp_path / "sampler_parts.json").read_text())
    expected = {"iteration_keys", "draws", "is_stable", *(f"{part}_{method}" for part in ("ask", "certificate")
                                                           for method in small_cholesky.METHODS)}
    assert set(document["parts"]) == expected
    assert all(timing["median_s"] > 0 for timing in document["parts"].values())
    assert small_cholesky.default_method() == "lapack"  # restored
    assert "| ask_unrolled |" in (tmp_path / "sampler_parts.md").read_text()


def test_the_loop_overhead_runs_the_trainers_loop_with_a_stand_in_engine(tmp_path):
    from benchmarks import loop_overhead

    loop_overhead.main(["--num-seeds", "1", "--iterations", "2", "--out", str(tmp_path)])
    document = json.loads((tmp_path / "loop_overhead.json").read_text())
    (row,) = document["rows"]
    assert row["rollouts_an_iteration"] == 15 and row["iterations"] == 2
    assert all(row[key] >= 0 for key in ("set_up_s", "between_iterations_s", "gap_median_s", "after_loop_s"))
    assert row["first_iteration_s"] > 0 and row["iteration_s"] > 0
    assert row["set_up_s"] + row["first_iteration_s"] + row["iteration_s"] <= row["total_s"]
    assert "| 1 | 15 |" in (tmp_path / "loop_overhead.md").read_text()


def test_the_loop_overhead_refuses_a_single_iteration(capsys):
    from benchmarks import loop_overhead

    assert "--iterations >= 2" in refused(loop_overhead.main, ["--iterations", "1"], capsys)


def test_warp_physics_times_the_rollout_against_its_physics_and_the_step_alone(tmp_path, capsys):
    # On this CPU MuJoCo Warp runs its CPU kernels uncaptured.
    arguments = ["--rollout-batch", "2", "--horizon", "1", "--worlds", "2", "--steps", "1", "--repeats", "1",
                 "--solver", "task", "--graph-cache-max", "64", "--trace", str(tmp_path / "trace"), "--top", "3",
                 "--out", str(tmp_path)]
    result = subprocess.run([sys.executable, "-m", "benchmarks.warp_physics", *arguments], cwd=REPO,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    document = json.loads((tmp_path / "warp_physics.json").read_text())
    rollout = document["rollout"]
    assert rollout["batch"] == 2 and rollout["engine_s"] > 0 and rollout["physics_only_s"] > 0
    # Without CUDA every call of a MuJoCo Warp function runs its body: the count is the engine's calls.
    bodies = {row["function"]: row["bodies_run"] for row in rollout["graph_captures"] if row["bodies_run"]}
    assert bodies == rollout["calls_per_rollout"] == {"_step_shim": 2 * 5, "_forward_shim": 3}, bodies
    # The traced rollout's host functions include the engine's call, and its validation of the starts.
    trace = rollout["trace"]
    assert trace["wall_s"] > 0 and len(trace["python"]) == 3 and trace["device"] == [] and trace["device_busy_s"] == 0
    assert any("__call__" in row["name"] for row in trace["python"]), trace["python"]
    assert rollout["with_graph_cache_max"]["graph_cache_max"] == 64 and rollout["with_graph_cache_max"]["engine_s"] > 0
    along = document["along_the_horizon"]
    assert [row["control_step"] for row in along["rows"]] == [1] and along["physics_of_a_rollout_s"] > 0
    assert [(row["worlds"], row["solver"]) for row in document["steps"]] == [(2, "task")]
    assert document["steps"][0]["physics_steps_per_second"] > 0 and document["steps"][0]["readings_forward_ms"] > 0
    stages = document["stages"]
    names = [row["stage"] for row in stages["stages"]]
    assert names[:3] == ["kinematics", "collision", "constraint rows"] and names[-1] == "integrator (implicit)", names
    assert all(row["ms"] > 0 for row in stages["stages"]) and stages["step_ms"] > 0
    assert "| the whole step |" in (tmp_path / "warp_physics.md").read_text()
    assert "| 2 | task |" in (tmp_path / "warp_physics.md").read_text()
    from benchmarks import warp_physics

    assert "must be an integer >= 1, got 0" in refused(warp_physics.main, ["--worlds", "0"], capsys)
    assert "at most the horizon (4), got 5" in refused(warp_physics.main, ["--horizon", "4", "--state-steps", "5"],
                                                       capsys)


def test_the_control_step_is_timed_alone_and_its_trace_lists_its_operations(tmp_path, capsys):
    from benchmarks import control_step

    control_step.main(["--batch", "2", "--horizon", "2", "--repeats", "1", "--trace", str(tmp_path / "trace"),
                       "--top", "3", "--out", str(tmp_path)])
    document = json.loads((tmp_path / "control_step.json").read_text())
    (row,) = document["rows"]
    assert row["batch"] == 2 and row["horizon"] == 2 and row["ms_per_control_step"] > 0
    assert not document["skip_unneeded_fallback"] and "device" in document["machine"]
    operations = document["operations"][control_step.TRACE_PHASE]["operations"]
    assert sum(us for _count, us in operations.values()) > 0
    table = (tmp_path / "control_step.md").read_text()
    assert "| 2 | 3 |" in table and f"### {control_step.TRACE_PHASE}:" in table
    assert "must be an integer >= 1, got 0" in refused(control_step.main, ["--batch", "0"], capsys)


def test_the_step_dispatch_times_each_design_and_counts_the_steps_equations(tmp_path, capsys):
    from benchmarks import step_dispatch

    step_dispatch.main(["--num-rollouts", "2", "--horizon", "2", "--repeats", "1", "--out", str(tmp_path)])
    document = json.loads((tmp_path / "step_dispatch.json").read_text())
    assert document["control_steps"] == 3 and "device" in document["machine"]
    rows, size = document["packed_inputs_shape"]
    assert rows == 2 and size > 0
    assert set(document["compiled_rollout_us_per_step"]) == set(step_dispatch.CALLBACKS)
    twin, step = document["numpy_twin"], document["compiled_step"]
    timings = [document["engine_us_per_step"], document["compiled_engine_us_per_step"],
               document["dispatch_us_per_call"],
               *document["compiled_rollout_us_per_step"].values(), *twin["numpy_us_per_operation"].values(),
               *twin["estimate_us_per_step"].values(),
               *(step[path][key] for path in step_dispatch.TANK_LEVELS
                 for key in ("in_a_loop_us_per_call", "in_a_scan_us_per_step"))]
    assert all(np.isfinite(us) and us > 0 for us in timings), timings
    count = twin["equations"]
    assert count["common_path_arithmetic"] < count["common_path"] < count["with_fallback"]
    assert count["common_path_arithmetic"] < count["with_fallback_arithmetic"] < count["with_fallback"]
    assert sum(twin["common_path_by_primitive"].values()) == sum(twin["common_path_by_cost_kind"].values()) \
        == count["common_path"]
    assert {"dot_general", "select_n", "reduce_sum"} <= set(twin["common_path_by_primitive"])
    assert twin["estimate_us_per_step"]["arithmetic"] < twin["estimate_us_per_step"]["every_equation"]
    # A full tank sent every step timed down the common path, an empty one through the fallback.
    for key in ("loop_calls_whose_gate_acted", "scan_steps_whose_gate_acted"):
        assert step["common_path"][key] == 0 and step["fallback_every_step"][key] == step["calls"], step
    assert "| (a) NumPy twin, ESTIMATE: arithmetic |" in (tmp_path / "step_dispatch.md").read_text()
    assert "must be an integer >= 1, got 0" in refused(step_dispatch.main, ["--num-rollouts", "0"], capsys)


def test_the_step_dispatch_counts_a_conds_branches_apart_and_looks_into_nested_programs():
    import jax
    import jax.numpy as jnp

    from benchmarks.step_dispatch import BATCHED_MATMUL, cost_kind, equations

    def program(x):
        inner = jax.jit(lambda y: jnp.sin(y) * 2.0 + 3.0)
        return jax.lax.cond(jnp.sum(x) > 0, lambda: x + 1.0, lambda: inner(x))

    jaxpr = jax.make_jaxpr(program)(jnp.ones(3)).jaxpr
    names = {fallback: [eq.primitive.name for eq in equations(jaxpr, with_fallback=fallback)]
             for fallback in (False, True)}
    assert names[False] == ["reduce_sum", "gt", "convert_element_type", "add"], names
    assert names[True] == ["reduce_sum", "gt", "convert_element_type", "sin", "mul", "add"], names
    products = jax.make_jaxpr(lambda a, b: (a[0] @ b[0], a @ b))(jnp.ones((4, 2, 2)), jnp.ones((4, 2, 2))).jaxpr
    assert [cost_kind(eq) for eq in equations(products, with_fallback=False) if eq.primitive.name == "dot_general"] \
        == ["np.matmul", BATCHED_MATMUL]


def test_the_scaling_figure_labels_each_curve_with_where_it_ran_and_refuses_other_files(tmp_path, capsys):
    from benchmarks import scaling

    gpu = "gpu: NVIDIA H100 80GB HBM3 x1 (x86_64), 16 CPU cores"
    rows = [{"task": "block_task2", "engine": engine, "solver": "task", "passivity": "tank", "batch": batch,
             "physics_steps_per_second": rate, "skipped": None}
            for engine, batch, rate in (("warp", 1024, 1.5e6), ("warp", 16384, 1.5e7), ("native", 1024, 1e6),
                                        ("native_loop", 1024, 2e6))]
    rows.append({"task": "block_task2", "engine": "mjx", "solver": "task", "batch": 65536, "skipped": "no GPU"})
    sweep = {"device": "cpu: cpu x1 (x86_64), 2 CPU cores", "task": "block_task2", "backend": "native",
             "rows": [{"num_seeds": 1, "phases": {"ask": 0.01, "rollouts": 0.04}},
                      {"num_seeds": 64, "phases": {"ask": 0.2, "rollouts": 2.5}, "whole": {"iteration_s": 2.6}}]}
    gpu_sweep = {"device": gpu, "date": "2026-12-15", "task": "block_task2", "backend": "warp",
                 "rows": [{"num_seeds": 1024, "phases": {"rollouts": 0.7}}]}
    (tmp_path / "throughput.json").write_text(json.dumps({"device": gpu, "date": "2026-12-15", "rows": rows}))
    (tmp_path / "sweep.json").write_text(json.dumps(sweep))
    (tmp_path / "gpu_sweep.json").write_text(json.dumps(gpu_sweep))
    scaling.main(["--throughput", str(tmp_path / "throughput.json"),
                  "--sweeps", str(tmp_path / "sweep.json"), str(tmp_path / "gpu_sweep.json"),
                  "--out", str(tmp_path / "scaling.png")])
    printed = capsys.readouterr().out
    assert "physics steps/s, block_task2 warp on H100 80GB HBM3 (2026-12-15): 1024 -> 1.5e+06, 16384 -> 1.5e+07" \
        in printed
    assert "block_task2 native on 16 CPU cores beside H100 80GB HBM3 (2026-12-15): 1024 -> 1e+06" in printed
    assert "native_loop on 16 CPU cores, control step on H100 80GB HBM3 (2026-12-15): 1024 -> 2e+06" in printed
    assert "mjx" not in printed  # a skipped row draws nothing
    assert "s per ES iteration, block_task2 native on 2 CPU cores: 1 -> 0.05, 64 -> 2.6" in printed  # phases' sum,
    # else the whole run's; and a sweep whose label is a throughput curve's is printed too
    assert "s per ES iteration, block_task2 warp on H100 80GB HBM3 (2026-12-15): 1024 -> 0.7" in printed
    assert (tmp_path / "scaling.png").stat().st_size > 0
    assert scaling.medians([(1024, 2.0), (16, 1.0), (1024, 4.0)]) == [(16, 1.0), (1024, 3.0)]  # a row measured twice
    for arguments, message in ((["--sweeps", str(tmp_path / "throughput.json")], "has no task, backend"),
                               (["--throughput", str(tmp_path / "absent.json")], "cannot be read as JSON"),
                               ([], "give at least one --throughput or --sweeps file")):
        assert message in refused(scaling.main, arguments, capsys)


def test_the_checkpoint_cost_saves_the_trainers_state_both_ways_and_n_arrays(tmp_path, capsys):
    from benchmarks import checkpoint_cost

    checkpoint_cost.main(["--arrays", "1", "3", "--repeats", "1", "--out", str(tmp_path)])
    document = json.loads((tmp_path / "checkpoint_cost.json").read_text())
    state = document["search_state"]
    assert state["arrays"] > 10 and state["trainer_s"] > 0 and state["device_arrays_s"] > 0
    assert [row["arrays"] for row in document["rows"]] == [1, 3] and all(row["save_s"] > 0 for row in document["rows"])
    assert "| 3 |" in (tmp_path / "checkpoint_cost.md").read_text()
    assert "--arrays and --repeats must be integers >= 1" in refused(checkpoint_cost.main, ["--arrays", "0"], capsys)
