"""Bad input is refused where it enters, with a message that says what would be right."""

import jax
import mujoco
import numpy as np
import pytest

from imogic_jax.rollout import make_rollout, resolve_backend, rollout
from tests.rollout.rollout_helpers import spring_dampers

BATCH = 3


@pytest.fixture(scope="module")
def fn(point_mass_task):
    return make_rollout(point_mass_task, backend="native", num_rollouts=BATCH, horizon=1)


@pytest.fixture(scope="module")
def inputs():
    params = spring_dampers(np.full((BATCH, 2), 100.0), mass=1.0, num_components=1,
                            rng=np.random.default_rng(0))
    return params, np.zeros((BATCH, 2))


def test_valid_inputs_run(fn, inputs):
    assert fn(*inputs).total_return.shape == (BATCH,)


def test_unknown_backend(point_mass_task):
    allowed = r"'auto', 'mjx', 'native', 'native_loop', 'warp'"
    with pytest.raises(ValueError, match=rf"unknown rollout backend 'jax'.*{allowed}"):
        make_rollout(point_mass_task, backend="jax", num_rollouts=BATCH)


def test_auto_backend_follows_jax():
    expected = "native" if jax.default_backend() == "cpu" else "warp"  # warp-lang is a test dependency
    assert resolve_backend("auto") == expected


def test_without_a_compiler_the_native_engine_says_so_and_auto_takes_the_loop(point_mass_task, monkeypatch):
    from imogic_jax.rollout import native_kernel

    monkeypatch.setenv("CXX", "")
    monkeypatch.setattr(native_kernel.shutil, "which", lambda _name: None)
    with pytest.raises(native_kernel.KernelUnavailableError, match="needs a C\\+\\+17 compiler.*backend=native_loop"):
        native_kernel._compiler()

    def unbuildable():
        raise native_kernel.KernelUnavailableError("no compiler here")

    monkeypatch.setattr(native_kernel, "_library", unbuildable)
    assert native_kernel.kernel_unavailable() == "no compiler here"
    if jax.default_backend() == "cpu":
        assert resolve_backend("auto") == "native_loop"
    with pytest.raises(native_kernel.KernelUnavailableError, match="no compiler here"):
        make_rollout(point_mass_task, backend="native", num_rollouts=BATCH + 1)  # a new engine, not a cached one


def test_the_native_engine_refuses_to_split_its_batch(point_mass_task):
    with pytest.raises(ValueError, match="backend=native .* does not split it over devices; sharding=always is "
                                         "allowed with backend=native_loop, mjx or warp"):
        make_rollout(point_mass_task, backend="native", num_rollouts=BATCH, sharding="always")


@pytest.mark.parametrize("name", ["num_rollouts", "decimation", "horizon"])
def test_sizes_must_be_positive_integers(point_mass_task, name):
    options = {"num_rollouts": BATCH, name: 0}
    with pytest.raises(ValueError, match=f"{name} must be a positive integer"):
        make_rollout(point_mass_task, backend="native", **options)


def test_wrong_dimension(fn, inputs):
    params, qpos = inputs
    three_d = spring_dampers(np.full((BATCH, 3), 100.0), mass=1.0, num_components=1,
                             rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"base_stiffness has shape \(3, 3, 3\), expected "
                                         r"\(3, 2, 2\).*D = task.dim = 2"):
        fn(three_d, qpos)


def test_components_must_agree(fn, inputs):
    params, qpos = inputs
    with pytest.raises(ValueError, match=r"attractors has shape \(3, 2, 2\), expected "
                                         r"\(3, 1, 2\).*K = 1 from params.sharpness"):
        fn(params._replace(attractors=np.zeros((BATCH, 2, 2))), qpos)


def test_leading_axis_must_be_num_rollouts(fn, inputs):
    params, qpos = inputs
    fewer = jax.tree.map(lambda leaf: leaf[:2], params)
    with pytest.raises(ValueError, match=r"leading axes \(num_rollouts\) = \(3,\)"):
        fn(fewer, qpos)


def test_any_number_of_components(point_mass_task, inputs):
    _, qpos = inputs
    plain = spring_dampers(np.full((BATCH, 2), 100.0), mass=1.0)  # K = 0
    fn = make_rollout(point_mass_task, backend="native", num_rollouts=BATCH, horizon=1)
    assert np.all(np.isfinite(fn(plain, qpos).total_return))


def test_params_must_be_imogic_params(fn, inputs):
    params, qpos = inputs
    with pytest.raises(TypeError, match="IMogicParams"):
        fn(tuple(params), qpos)


def test_initial_qpos_shape(fn, inputs):
    params, _ = inputs
    with pytest.raises(ValueError, match=r"initial_qpos has shape \(3, 3\); expected "
                                         r"\(num_rollouts, nq\) = \(3, 2\)"):
        fn(params, np.zeros((BATCH, 3)))


def test_initial_qpos_rejected_by_task(fn, inputs):
    params, _ = inputs
    inside_the_channel = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.1]])
    with pytest.raises(ValueError, match="rejected by task 'point_mass': starts must lie left"):
        fn(params, inside_the_channel)


def test_population_wrapper_checks(point_mass_task, inputs):
    params, qpos = inputs
    with pytest.raises(ValueError, match=r"expected \(E, nq\)"):
        rollout(point_mass_task, params, qpos[0], backend="native", horizon=1)
    with pytest.raises(ValueError, match=r"expected \(P, K\)"):
        rollout(point_mass_task, jax.tree.map(lambda leaf: leaf[0], params), qpos,
                backend="native", horizon=1)


def test_mjx_solver_settings_apply_to_a_copy_and_bad_ones_are_named(point_mass_task):
    from imogic_jax.rollout.mjx_engine import solver_model
    from imogic_jax.tasks import make_task

    block = make_task("block_task2")
    changed = solver_model(block.model, block.mjx_solver)
    assert (changed.opt.iterations, changed.opt.ls_iterations, int(changed.opt.cone)) == (4, 8, 0)  # pyramidal
    assert (block.model.opt.iterations, block.model.opt.ls_iterations) == (20, 50)  # the native engine's stay
    assert solver_model(point_mass_task.model, {}) is point_mass_task.model
    assert solver_model(block.model, {"tolerance": 1e-6}).opt.tolerance == 1e-6 and block.model.opt.tolerance == 1e-8
    for settings, message in (({"iterations": 0}, "mjx_solver.iterations = 0"),
                              ({"cone": "round"}, "mjx_solver.cone = 'round'"),
                              ({"tolerance": 0.0}, "mjx_solver.tolerance = 0.0"),
                              ({"tolerance": "1e-6"}, "mjx_solver.tolerance = '1e-6'"),
                              ({"noslip": 2}, "unknown MJX solver setting")):
        with pytest.raises(ValueError, match=message):
            solver_model(block.model, settings)


def test_a_model_without_contacts_gets_pyramidal_cones_and_traces_on_mjx():
    """MJX 4.2.0's elliptic solver fails to trace without contacts; the cone changes nothing there."""
    from mujoco import mjx

    from imogic_jax.rollout.mjx_engine import solver_model
    from imogic_jax.tasks import make_task

    free = make_task("peg_in_hole", contacts=False)
    assert free.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC  # the task's own model keeps the MJCF's
    changed = solver_model(free.model, free.mjx_solver)
    assert changed.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    model = mjx.put_model(changed)
    jax.eval_shape(mjx.step, model, mjx.make_data(model))
