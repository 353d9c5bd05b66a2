"""MJX and the native engines (compiled and per-step loop) on the point-mass task: agreement,
stability record, divergence, compilation, and the population-major convenience wrapper."""

import contextlib
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax.rollout import Layer, make_rollout, rollout, stability_report
from tests.rollout.point_mass import GOAL
from tests.rollout.rollout_helpers import (
    BATCH,
    NUM_COMPONENTS,
    S_ATOL,
    SD_ATOL,
    V_ATOL,
    assert_free_motion_dissipates,
    replace_rows,
    spring_dampers,
    success_agreement,
)

BACKENDS = ("native", "native_loop", "mjx")

# Success of contact-rich rollouts: 16 of 16 agreed; outcomes near the 1 cm threshold may
# legitimately flip between float32 and float64 physics, so 14 of 16 are required.
MIN_AGREEMENT = 14 / 16


def run(task, backend, params, initial_qpos, **options):
    fn = make_rollout(task, backend=backend, num_rollouts=len(initial_qpos), **options)
    return jax.block_until_ready(fn(params, initial_qpos))


@pytest.fixture(scope="module")
def free_results(point_mass_task, free_inputs):
    return {backend: run(point_mass_task, backend, *free_inputs) for backend in BACKENDS}


@pytest.fixture(scope="module")
def contact_results(point_mass_task, contact_inputs):
    return {backend: run(point_mass_task, backend, *contact_inputs) for backend in BACKENDS}


def test_rollouts_shapes_and_dtypes(free_results, point_mass_task, free_inputs):
    horizon = point_mass_task.timing.horizon
    for result in free_results.values():
        assert result.s.shape == result.sd.shape == (BATCH, horizon + 1, 2)
        assert result.qpos.shape == (BATCH, horizon + 1, point_mass_task.model.nq)
        np.testing.assert_allclose(result.qpos[:, 0], free_inputs[1], rtol=1e-6)
        assert result.lyapunov.shape == (BATCH, horizon + 1)
        for field in ("total_return", "final_error", "energy_increase_max", "force_max"):
            assert getattr(result, field).shape == (BATCH,)
            assert getattr(result, field).dtype == np.float32
        assert result.success.dtype == result.diverged.dtype == bool
        assert set(result.reward_terms) == {"distance", "force"}
        np.testing.assert_allclose(
            sum(result.reward_terms.values()), result.total_return, rtol=1e-6
        )
        assert not np.any(result.diverged)


def test_engines_agree_in_free_motion(free_results):
    native, mjx = free_results["native"], free_results["mjx"]
    # No contact: the sphere (radius 0.03 m) stays clear of the faces at x = 0.2 m.
    assert np.max(native.s[..., 0]) + GOAL[0] < 0.15
    s_error = np.max(np.abs(native.s - mjx.s))
    sd_error = np.max(np.abs(native.sd - mjx.sd))
    v_error = np.max(np.abs(native.lyapunov - mjx.lyapunov))
    print(f"free motion, MJX vs native: |ds| {s_error:.1e} m, |dsd| {sd_error:.1e} m/s, "
          f"|dV| {v_error:.1e} J")
    assert s_error < S_ATOL and sd_error < SD_ATOL and v_error < V_ATOL
    np.testing.assert_allclose(native.total_return, mjx.total_return, rtol=1e-4)
    np.testing.assert_array_equal(native.success, mjx.success)


@pytest.mark.parametrize("backend", BACKENDS)
def test_lyapunov_non_increasing_in_free_motion(free_results, backend):
    result = free_results[backend]
    assert_free_motion_dissipates(result)
    np.testing.assert_allclose(result.lyapunov[:, 0], result.lyapunov.max(axis=1))
    # The soft policies dissipate a good part of V within 1 s.
    assert np.all(result.lyapunov[:, -1] < 0.8 * result.lyapunov[:, 0])


def test_engines_agree_on_contact_outcomes(contact_results):
    native, mjx = contact_results["native"], contact_results["mjx"]
    agreement = success_agreement(native, mjx)
    print(f"contact-rich point mass: success agreement {agreement:.3f} over {BATCH} "
          f"rollouts ({int(np.sum(native.success))} native successes)")
    assert agreement >= MIN_AGREEMENT
    # The set is contact-rich and mixed: some policies jam on the face beside the entrance.
    assert 0 < np.sum(native.success) < BATCH
    assert np.any(np.abs(native.final_error - 0.18) < 0.04)
    assert not np.any(native.diverged | mjx.diverged)


@pytest.mark.parametrize("backend", BACKENDS)
def test_diverged_rollout_is_flagged_and_isolated(point_mass_task, contact_inputs, backend):
    """With the paper's controller (the passivity layer's gate off): the layer would hold the
    absurd stiffness's energy (test_passivity_rollout.py), which is not the point here."""
    params, initial_qpos = contact_inputs
    ungated = Layer(gate=False)
    reference = run(point_mass_task, backend, params, initial_qpos, layer=ungated)
    # Rollout 3: stiffness 1e12 N/m; rollout 9: a NaN damping entry.
    absurd = spring_dampers(np.full((BATCH, 2), 1e12), mass=1.0, num_components=NUM_COMPONENTS)
    bad = replace_rows(params, [3], absurd)
    bad.base_damping[9, 0, 0] = np.nan
    result = run(point_mass_task, backend, bad, initial_qpos, layer=ungated)
    flagged = np.zeros(BATCH, bool)
    flagged[[3, 9]] = True
    np.testing.assert_array_equal(result.diverged, flagged)
    assert np.all(result.total_return[flagged] == -np.inf)
    assert not np.any(result.success[flagged])
    assert np.all(np.isnan(result.s[flagged, -1]))
    for name, field in result._asdict().items():
        expected = getattr(reference, name)
        if isinstance(field, dict):
            for term in field:
                np.testing.assert_array_equal(field[term][~flagged], expected[term][~flagged])
        else:
            np.testing.assert_array_equal(field[~flagged], expected[~flagged], err_msg=name)
    assert stability_report(result, tolerance=1e-3).num_diverged == 2
    # Behind the layer the absurd stiffness stays finite; the NaN policy is still flagged.
    gated = run(point_mass_task, backend, bad, initial_qpos)
    np.testing.assert_array_equal(gated.diverged, np.arange(BATCH) == 9)


@contextlib.contextmanager
def compilations():
    """Collects the messages of JAX's compilation log inside the block."""
    messages = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            yield messages
    finally:
        logger.removeHandler(handler)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.usefixtures("contact_results")  # the first call, which compiles
def test_second_call_does_not_compile(point_mass_task, contact_inputs, backend):
    params, initial_qpos = contact_inputs
    shifted = initial_qpos + np.array([0.0, 0.01])
    fn = make_rollout(point_mass_task, backend=backend, num_rollouts=BATCH)
    assert make_rollout(point_mass_task, backend=backend, num_rollouts=BATCH) is fn
    with compilations() as messages:
        jax.block_until_ready(fn(params, shifted))
    assert not [m for m in messages if m.startswith("Compiling")], messages


def test_population_major_flattening(point_mass_task, free_inputs):
    params, initial_qpos = free_inputs
    population = jax.tree.map(lambda leaf: leaf[:2], params)
    starts = initial_qpos[:4]
    result = rollout(point_mass_task, population, starts, backend="native", decimation=10)
    assert result.total_return.shape == (8,)
    assert result.s.shape == (8, 11, 2)  # t = 0, 10, ..., 100
    flat_params = jax.tree.map(lambda leaf: np.repeat(leaf, 4, axis=0), population)
    flat = run(point_mass_task, "native", flat_params, np.tile(starts, (2, 1)))
    np.testing.assert_array_equal(result.total_return, flat.total_return)
    np.testing.assert_array_equal(result.s, flat.s[:, ::10])
    np.testing.assert_array_equal(result.qpos, flat.qpos[:, ::10])
    # index p * E + e: parameter set p from start e
    single = run(point_mass_task, "native", jax.tree.map(lambda leaf: leaf[1:2], population),
                 starts[2:3])
    np.testing.assert_allclose(result.total_return[1 * 4 + 2], single.total_return[0], rtol=1e-6)


@pytest.mark.parametrize("inputs", ["free", "contact"])
def test_the_compiled_native_engine_steps_the_loops_trajectories(free_results, contact_results, inputs):
    """The same physics call for call and the same control step, group by group: the same bits."""
    results = {"free": free_results, "contact": contact_results}[inputs]
    compiled, loop = results["native"], results["native_loop"]
    for (path, got), expected in zip(jax.tree_util.tree_leaves_with_path(compiled), jax.tree.leaves(loop),
                                     strict=True):
        np.testing.assert_array_equal(got, expected, err_msg=jax.tree_util.keystr(path))


def test_the_native_kernel_stops_a_simulation_whose_warnings_rise(point_mass_task):
    """MuJoCo zeroes a control beyond mjMAXVAL and warns (mjWARN_BADCTRL): the kernel's step marks
    that simulation no longer alive, does not step a simulation that is not, and steps the rest."""
    from imogic_jax.rollout.native_kernel import READ_TARGET, STEP_TARGET, Kernel

    kernel = Kernel(point_mass_task.model, nsim=3, nstep=2, fields=("qpos", "qvel"))
    assert kernel.size == point_mass_task.model.nq + point_mass_task.model.nv
    written = (jax.ShapeDtypeStruct((3, kernel.size), jnp.float32), jax.ShapeDtypeStruct((3,), bool))

    @jax.jit
    def two_steps(address, ctrl):
        _, alive = jax.ffi.ffi_call(READ_TARGET, written, has_side_effect=True)(address)
        first = jax.ffi.ffi_call(STEP_TARGET, written, has_side_effect=True)(address, ctrl, alive)
        return first, jax.ffi.ffi_call(STEP_TARGET, written, has_side_effect=True)(address, ctrl, first[1])

    start = np.array([[-0.2, 0.0], [-0.2, 0.05], [-0.2, -0.05]])
    kernel.reset(start)
    ctrl = np.zeros((3, point_mass_task.model.nu), np.float32)
    ctrl[1, 0] = 1e11  # beyond mjMAXVAL (1e10)
    ctrl[2, 0] = 1.0
    (after_one, alive_one), (after_two, alive_two) = jax.device_get(two_steps(kernel.address, ctrl))
    np.testing.assert_array_equal(alive_one, [True, False, True])
    np.testing.assert_array_equal(alive_two, [True, False, True])
    np.testing.assert_array_equal(after_one[0, :2], start[0].astype(np.float32))  # at rest, no force: still
    assert after_one[2, 0] > start[2, 0]  # pushed along +x
    np.testing.assert_array_equal(after_two[1], after_one[1])  # not stepped again
    assert after_two[2, 0] > after_one[2, 0]


def test_native_loop_flags_a_simulation_that_mujoco_resets(point_mass_task, contact_inputs):
    """MuJoCo's C engine resets a simulation whose velocity exceeds mjMAXVAL (warning
    mjWARN_BADQVEL) instead of letting it go non-finite; the engine must catch that."""
    params, initial_qpos = contact_inputs
    engine = make_rollout(point_mass_task, backend="native_loop", num_rollouts=BATCH).engine
    engine(jax.tree.map(jnp.asarray, params), initial_qpos)  # validated, JAX's float
    batch = engine._batch
    batch.bind("qvel")[5] = 1e11
    warnings = batch.warning[:, :, 1].copy()
    alive = engine._advance(np.ones(BATCH, bool), warnings)
    np.testing.assert_array_equal(alive, np.arange(BATCH) != 5)
    np.testing.assert_array_equal(batch.bind("qvel")[5], 0.0)  # reset, not non-finite


def test_the_device_mesh_pads_a_batch_splits_only_what_it_can_and_refuses_unknown_settings(monkeypatch):
    import jax

    from imogic_jax.rollout import devices

    device = jax.local_devices()[0]
    assert devices.batch_mesh(3, "rollouts") is None  # one device under auto: the plain program
    assert devices.batch_mesh(3, "rollouts", "always").size == 1
    with pytest.raises(ValueError, match="unknown sharding 'sometimes'; choose one of"):
        devices.batch_mesh(3, "rollouts", "sometimes")
    monkeypatch.setattr(jax, "local_devices", lambda: [device, device])
    assert devices.batch_mesh(3, "rollouts", "never") is None
    with pytest.warns(UserWarning, match="groups: 1 are too few to split over 2 devices; running on one"):
        assert devices.batch_mesh(1, "groups") is None
    assert [devices.padded_size(n, devices.batch_mesh(n, "rollouts")) for n in (2, 3, 5)] == [2, 4, 6]
