"""Figures from synthetic metrics and an i-MOGIC parameter set; rollout videos with and without
an OpenGL context."""

import logging

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from imogic_jax.policy import IMogicParams, impedance, potential
from imogic_jax.training import figures, video

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NUM_SEEDS, NUM_ITERATIONS, NUM_SAMPLES = 3, 10, 15
DT = 0.01


def synthetic_records(seed: int, *, num_components: int = 2) -> list[dict]:
    rng = np.random.default_rng(seed)
    factors = figures.FACTORS if num_components else figures.FACTORS[:2]
    records = []
    for iteration in range(1, NUM_ITERATIONS + 1):
        progress = iteration / NUM_ITERATIONS
        records.append({
            "iteration": iteration, "seed": seed, "rollouts": iteration * NUM_SAMPLES,
            "return_mean": -100.0 * (1 - progress) + rng.normal(), "return_elite": -80.0 * (1 - progress),
            "success_rate": min(1.0, progress + 0.1 * rng.random()),
            "dof": {name: 3.0 * np.exp(progress * (index + 2)) for index, name in enumerate(factors)},
            "entropy": {name: 10.0 - progress * (index + 2) for index, name in enumerate(factors)},
            "attractor_std": 0.05 * (1 - progress) if num_components else float("nan"),
            "sharpness_std": 0.5 * (1 - progress) if num_components else float("nan"),
            "stability_violations": 0, "energy_increase_max": 0.0, "energy_rises": 0, "diverged": 0,
            "update_skipped": False, "wall_s": 0.1,
        })
    return records


@pytest.fixture
def metrics_by_seed():
    return {seed: synthetic_records(seed) for seed in range(NUM_SEEDS)}


@pytest.fixture
def params():
    """K = 2 components on D = 2; an anisotropic S0 to catch a transposed grid."""
    return IMogicParams(
        base_stiffness=jnp.array([[200.0, 20.0], [20.0, 50.0]]),
        base_damping=jnp.array([[30.0, 0.0], [0.0, 15.0]]),
        stiffness=jnp.array([[[100.0, 0.0], [0.0, 10.0]], [[20.0, 5.0], [5.0, 80.0]]]),
        damping=jnp.array([[[10.0, 0.0], [0.0, 2.0]], [[3.0, 0.0], [0.0, 8.0]]]),
        attractors=jnp.array([[0.03, 0.05], [-0.02, 0.04]]),
        sharpness=jnp.array([5.0, 0.5]),
    )


def converging_paths(num_rollouts: int, dim: int, steps: int = 101) -> np.ndarray:
    """(R, steps, dim) damped spirals from random starts to the origin."""
    rng = np.random.default_rng(0)
    starts = rng.uniform(-0.1, 0.1, size=(num_rollouts, 1, dim))
    time = np.linspace(0.0, 1.0, steps)[None, :, None]
    wobble = 0.01 * np.sin(12 * time + np.arange(dim)) * np.exp(-3 * time)
    return starts * np.exp(-4 * time) + wobble


def assert_png(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 10_000, path


def test_series_aligns_seeds_on_iterations():
    metrics = {0: synthetic_records(0), 1: synthetic_records(1)[:5]}
    iterations, values = figures.series(metrics, "dof", "base_stiffness")
    np.testing.assert_array_equal(iterations, np.arange(1, NUM_ITERATIONS + 1))
    assert values.shape == (2, NUM_ITERATIONS)
    assert np.isnan(values[1, 5:]).all() and np.isfinite(values[1, :5]).all()
    np.testing.assert_allclose(values[0, -1], 3.0 * np.exp(2.0))
    _, missing = figures.series(metrics, "dof", "no_such_factor")
    assert np.isnan(missing).all()


def test_training_figures(metrics_by_seed, tmp_path):
    assert_png(figures.learning_curve(metrics_by_seed, tmp_path / "learning_curve.png"))
    assert_png(figures.dof_growth(metrics_by_seed, tmp_path / "dof_growth.png"))
    assert_png(figures.exploration_std(metrics_by_seed, tmp_path / "exploration_std.png"))


def test_training_figures_without_mixture_components(tmp_path):
    metrics = {seed: synthetic_records(seed, num_components=0) for seed in range(NUM_SEEDS)}
    assert_png(figures.dof_growth(metrics, tmp_path / "dof_growth.png"))
    assert_png(figures.exploration_std(metrics, tmp_path / "exploration_std.png"))
    assert_png(figures.learning_curve({0: metrics[0]}, tmp_path / "one_seed.png"))


def test_lyapunov_energy(tmp_path):
    time = DT * np.arange(201)
    first = 40.0 * np.exp(-2 * time) + 5.0  # stuck against a wall: V does not reach zero
    last = 60.0 * np.exp(-5 * time)
    assert_png(figures.lyapunov_energy(first, last, DT, tmp_path / "lyapunov.png"))


def rollout_impedance(params, path):
    stiffness, damping = jax.vmap(impedance, in_axes=(None, 0))(params, jnp.asarray(path))
    return np.asarray(stiffness), np.asarray(damping)


def test_impedance_along_a_2d_path(params, tmp_path):
    path = converging_paths(1, 2)[0]
    stiffness, damping = rollout_impedance(params, path)
    out = figures.impedance_along_rollout(stiffness, damping, DT, tmp_path / "impedance.png",
                                          every=10, positions=path)
    assert_png(out)


def test_impedance_in_6d_and_with_a_diverged_tail(tmp_path):
    rng = np.random.default_rng(1)
    factors = rng.normal(size=(101, 6, 6))
    stiffness = 100.0 * np.eye(6) + np.einsum("tij,tkj->tik", factors, factors)
    damping = 0.1 * stiffness
    stiffness[90:] = np.nan
    assert_png(figures.impedance_along_rollout(stiffness, damping, DT, tmp_path / "impedance6.png",
                                               every=20))
    with pytest.raises(ValueError, match="every"):
        figures.impedance_along_rollout(stiffness, damping, DT, tmp_path / "bad.png", every=0)


def test_potential_grid_matches_the_policy(params):
    xs, ys = np.linspace(-0.1, 0.2, 4), np.linspace(-0.3, 0.1, 3)
    grid = figures._potential_grid(params, xs, ys)
    assert grid.shape == (3, 4)
    for row, y in enumerate(ys):
        for column, x in enumerate(xs):
            expected = float(potential(params, jnp.array([x, y])))
            np.testing.assert_allclose(grid[row, column], expected, rtol=1e-5)


def test_potential_contour(params, tmp_path):
    paths = converging_paths(2, 2)
    walls = [((0.0, -0.03), (0.08, 0.005)), ((0.05, 0.02), (0.005, 0.03))]
    first = params._replace(stiffness=jnp.zeros_like(params.stiffness))
    out = figures.potential_contour(first, paths[0] + 0.02, params, paths[1], tmp_path / "potential.png",
                                    goal_offset=(0.3, 0.1), walls=walls)
    assert_png(out)


def test_potential_contour_rejects_6d(params, tmp_path):
    six = IMogicParams(jnp.eye(6), jnp.eye(6), jnp.zeros((0, 6, 6)), jnp.zeros((0, 6, 6)),
                       jnp.zeros((0, 6)), jnp.zeros((0,)))
    path = converging_paths(1, 6)[0]
    with pytest.raises(ValueError, match="2-D tasks"):
        figures.potential_contour(six, path, six, path, tmp_path / "potential.png")


@pytest.mark.parametrize("dim", [2, 6])
def test_trajectories_from_random_starts(dim, tmp_path):
    paths = converging_paths(5, dim)
    success = np.array([True, False, True, True, False])
    assert_png(figures.trajectories_from_random_starts(paths, DT, tmp_path / f"starts{dim}.png",
                                                       success=success))
    assert_png(figures.trajectories_from_random_starts(paths, DT, tmp_path / f"plain{dim}.png"))


def test_exploration_extent(tmp_path):
    rng = np.random.default_rng(2)
    distances = [np.abs(rng.normal(0.05, 0.02 / (i + 1), size=15 * 201)) for i in range(10)]
    assert_png(figures.exploration_extent(distances, tmp_path / "extent.png"))
    with pytest.raises(ValueError, match="finite distance"):
        figures.exploration_extent([np.array([np.nan])], tmp_path / "bad.png")


def test_comparison_figures(metrics_by_seed, tmp_path):
    panels = {"block_task2": {"K=8": metrics_by_seed, "K=1": {0: synthetic_records(7)}}}
    assert_png(figures.success_comparison(panels, tmp_path / "curves.png"))
    success = np.array([[0.2, np.nan], [0.8, 0.93]])
    assert_png(figures.success_heatmap(success, [1, 8], [1.0, 10.0], tmp_path / "heatmap.png",
                                       title="block_task2"))


# Rollout videos.

BOX_XML = """
<mujoco>
  <worldbody>
    <light pos="0 0 2"/>
    <geom type="plane" size="0.5 0.5 0.01"/>
    <body pos="0 0 0.1"><freejoint/><geom type="box" size="0.05 0.05 0.05" rgba="0.8 0.2 0.2 1"/></body>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def box():
    model = mujoco.MjModel.from_xml_string(BOX_XML)
    qpos = np.tile(model.qpos0, (20, 1))
    qpos[:, 0] = np.linspace(-0.2, 0.2, 20)
    return model, qpos


def test_video_without_an_opengl_context_logs_one_notice(box, tmp_path, monkeypatch, caplog):
    # MUJOCO_GL=disable is MuJoCo's own "no OpenGL": what a machine without EGL and OSMesa sees.
    monkeypatch.setenv("MUJOCO_GL", "disable")
    model, qpos = box
    with caplog.at_level(logging.INFO, logger=video.__name__):
        assert video.render_rollout(model, qpos, tmp_path / "rollout.mp4", fps=100) is None
    notices = [record for record in caplog.records if record.name == video.__name__]
    assert len(notices) == 1 and notices[0].levelno == logging.WARNING
    message = notices[0].getMessage()
    assert "no offscreen OpenGL context" in message and "MUJOCO_GL=disable" in message
    assert "\n" not in message
    assert not list(tmp_path.iterdir())


def test_video_with_the_default_platforms(box, tmp_path, monkeypatch, caplog):
    """Writes a video where EGL or OSMesa works, else skips it with the notice."""
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    model, qpos = box
    with caplog.at_level(logging.INFO, logger=video.__name__):
        written = video.render_rollout(model, qpos, tmp_path / "rollout.mp4", fps=100, width=160,
                                       height=120)
    if written is None:
        assert "no offscreen OpenGL context" in caplog.text
    else:
        assert written.endswith((".mp4", ".gif"))
        data = open(written, "rb").read()
        assert len(data) > 1000
        if written.endswith(".gif"):
            from PIL import Image

            with Image.open(written) as image:
                # 20 rows at 100 Hz, one frame in every 4 for 25 frames per second.
                assert image.n_frames == 5 and image.size == (160, 120)


def test_video_rejects_bad_input(box, tmp_path):
    model, qpos = box
    with pytest.raises(ValueError, match="nq = 7"):
        video.render_rollout(model, qpos[:, :3], tmp_path / "rollout.gif", fps=100)
    with pytest.raises(ValueError, match="no camera 'side'"):
        video.render_rollout(model, qpos, tmp_path / "rollout.gif", fps=100, camera="side")


def test_video_that_fails_after_the_context_logs_one_notice(box, tmp_path, caplog):
    model, qpos = box
    for suffix in (".mp4", ".gif"):
        (tmp_path / f"rollout{suffix}").mkdir()  # the video file cannot be written
    with caplog.at_level(logging.INFO, logger=video.__name__):
        assert video.render_rollout(model, qpos, tmp_path / "rollout.gif", fps=100, width=64, height=48) is None
    notices = [record.getMessage() for record in caplog.records if record.name == video.__name__]
    assert len(notices) == 1 and "skipping" in notices[0]
