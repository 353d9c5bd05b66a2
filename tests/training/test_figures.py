"""Figures from synthetic metrics and an i-MOGIC parameter set; rollout videos with and without
an OpenGL context."""

import logging
from pathlib import Path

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


def lines_by_label(ax) -> dict:
    return {line.get_label(): line for line in ax.get_lines()}


def test_series_aligns_seeds_on_iterations():
    metrics = {0: synthetic_records(0), 1: synthetic_records(1)[:5]}
    iterations, values = figures.series(metrics, "dof", "base_stiffness")
    np.testing.assert_array_equal(iterations, np.arange(1, NUM_ITERATIONS + 1))
    assert values.shape == (2, NUM_ITERATIONS)
    assert np.isnan(values[1, 5:]).all() and np.isfinite(values[1, :5]).all()
    np.testing.assert_allclose(values[0, -1], 3.0 * np.exp(2.0))
    _, missing = figures.series(metrics, "dof", "no_such_factor")
    assert np.isnan(missing).all()


def test_learning_curve_draws_the_seed_mean_with_a_band(metrics_by_seed, tmp_path):
    fig = figures.learning_curve(metrics_by_seed)
    ax_return, ax_success = fig.axes[:2]
    returns = np.array([[r["return_mean"] for r in records] for records in metrics_by_seed.values()])
    mean_line = lines_by_label(ax_return)["all rollouts"]
    np.testing.assert_allclose(mean_line.get_xdata(), np.arange(1, NUM_ITERATIONS + 1))
    np.testing.assert_allclose(mean_line.get_ydata(), returns.mean(axis=0))
    assert "elites" in lines_by_label(ax_return)
    band = ax_return.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(returns.min()) and band.max() == pytest.approx(returns.max())
    success = np.array([[r["success_rate"] for r in records] for records in metrics_by_seed.values()])
    np.testing.assert_allclose(lines_by_label(ax_success)["success rate"].get_ydata(), 100 * success.mean(axis=0))
    assert ax_success.get_ylim() == (-3, 103) and "success rate" in ax_success.get_ylabel()
    assert "mean of 3 seeds" in fig.get_suptitle()
    # The top axis counts rollouts: N_s = 15 per iteration.
    top = [child for ax in (ax_return, ax_success) for child in ax.child_axes if child.get_xlabel() == "rollouts"]
    assert len(top) == 2
    path = figures.save(fig, tmp_path / "learning_curve.png")
    assert path.read_bytes()[:8] == PNG_SIGNATURE


def test_dof_growth_draws_ln_dof_and_entropy_per_factor(metrics_by_seed):
    fig = figures.dof_growth(metrics_by_seed)
    ax_dof, ax_entropy = fig.axes
    lines = lines_by_label(ax_dof)
    assert set(lines) == {figures.FACTOR_LABELS[name] for name in figures.FACTORS}
    expected = np.mean([[np.log(r["dof"]["stiffness"]) for r in records] for records in metrics_by_seed.values()], 0)
    np.testing.assert_allclose(lines["$S^k$"].get_ydata(), expected)
    assert ax_dof.get_ylabel() == r"ln $\nu$" and len(ax_entropy.get_lines()) == len(figures.FACTORS)


def test_figures_without_mixture_components_say_so():
    metrics = {seed: synthetic_records(seed, num_components=0) for seed in range(NUM_SEEDS)}
    assert set(lines_by_label(figures.dof_growth(metrics).axes[0])) == {"$S^0$", "$D^0$"}
    ax_attractor, ax_sharpness = figures.exploration_std(metrics).axes
    for ax in (ax_attractor, ax_sharpness):
        assert [text.get_text() for text in ax.texts] == ["no mixture components (K = 0)"]
        assert not ax.get_lines()
    one_seed = figures.learning_curve({0: metrics[0]})
    assert "1 seed" in one_seed.get_suptitle() and not one_seed.axes[0].collections  # no band for one seed


def test_lyapunov_energy_reports_the_largest_rise():
    time = DT * np.arange(201)
    first = 40.0 * np.exp(-2 * time) + 5.0  # stuck against a wall: V does not reach zero
    last = 60.0 * np.exp(-5 * time)
    last[100] += 1.0  # one rise of about 1 J
    (ax,) = figures.lyapunov_energy(first, last, DT).axes
    lines = ax.get_lines()
    np.testing.assert_allclose(lines[0].get_xdata(), time)
    np.testing.assert_allclose(lines[1].get_ydata(), last)
    labels = [line.get_label() for line in lines]
    rise = np.max(np.diff(last))  # the 1 J bump on a decaying V
    assert labels == ["first iteration (largest rise 0 J)", f"last iteration (largest rise {rise:.2g} J)"]
    assert ax.get_ylim()[0] == 0.0


def rollout_impedance(params, path):
    stiffness, damping = jax.vmap(impedance, in_axes=(None, 0))(params, jnp.asarray(path))
    return np.asarray(stiffness), np.asarray(damping)


def test_impedance_along_a_2d_path(params):
    path = converging_paths(1, 2)[0]
    stiffness, damping = rollout_impedance(params, path)
    fig = figures.impedance_along_rollout(stiffness, damping, DT, every=10, positions=path)
    ax_stiffness, ax_damping, ax_path_stiffness, ax_path_damping = fig.axes[:4]
    eigenvalues = np.linalg.eigvalsh(stiffness)
    np.testing.assert_allclose(lines_by_label(ax_stiffness)[r"$\lambda_2$"].get_ydata(), eigenvalues[:, 1], rtol=1e-6)
    assert "N/m" in ax_stiffness.get_ylabel() and "N s/m" in ax_damping.get_ylabel()
    # One ellipse every 10 steps of the 101, on the path.
    assert len(ax_path_stiffness.patches) == 11 and len(ax_path_damping.patches) == 11
    np.testing.assert_allclose(lines_by_label(ax_path_stiffness)["path"].get_xydata(), path)


def test_impedance_in_6d_and_with_a_diverged_tail():
    rng = np.random.default_rng(1)
    factors = rng.normal(size=(101, 6, 6))
    stiffness = 100.0 * np.eye(6) + np.einsum("tij,tkj->tik", factors, factors)
    damping = 0.1 * stiffness
    stiffness[90:] = np.nan
    fig = figures.impedance_along_rollout(stiffness, damping, DT, every=20)
    ax_stiffness = fig.axes[0]
    assert len(fig.axes) == 2 and "N m/rad" in ax_stiffness.get_ylabel()
    largest = lines_by_label(ax_stiffness)[r"$\lambda_6$"].get_ydata()
    assert np.isnan(largest[90:]).all() and np.isfinite(largest[:90]).all()
    with pytest.raises(ValueError, match="every"):
        figures.impedance_along_rollout(stiffness, damping, DT, every=0)


def test_potential_grid_matches_the_policy(params):
    xs, ys = np.linspace(-0.1, 0.2, 4), np.linspace(-0.3, 0.1, 3)
    grid = figures._potential_grid(params, xs, ys)
    assert grid.shape == (3, 4)
    for row, y in enumerate(ys):
        for column, x in enumerate(xs):
            expected = float(potential(params, jnp.array([x, y])))
            np.testing.assert_allclose(grid[row, column], expected, rtol=1e-5)


def test_potential_contour_draws_walls_paths_and_the_goal(params):
    paths = converging_paths(2, 2)
    walls = [((0.0, -0.03), (0.08, 0.005)), ((0.05, 0.02), (0.005, 0.03))]
    first = params._replace(stiffness=jnp.zeros_like(params.stiffness))
    offset = np.array([0.3, 0.1])
    fig = figures.potential_contour(first, paths[0] + 0.02, params, paths[1], goal_offset=offset, walls=walls)
    ax_first, ax_last = fig.axes[:2]  # then the two colour bars
    for ax, path in ((ax_first, paths[0] + 0.02), (ax_last, paths[1])):
        lines = lines_by_label(ax)
        np.testing.assert_allclose(lines["path"].get_xydata(), path + offset)
        np.testing.assert_allclose(lines["goal"].get_xydata(), [offset])
        assert len(ax.patches) == len(walls)
        np.testing.assert_allclose(ax.patches[0].get_xy(), np.array(walls[0][0]) - walls[0][1] + offset)
        assert ax.collections  # the filled contours
    assert [ax_first.get_title(), ax_last.get_title()] == ["first iteration", "last iteration"]


def test_potential_contour_rejects_6d():
    six = IMogicParams(jnp.eye(6), jnp.eye(6), jnp.zeros((0, 6, 6)), jnp.zeros((0, 6, 6)),
                       jnp.zeros((0, 6)), jnp.zeros((0,)))
    path = converging_paths(1, 6)[0]
    with pytest.raises(ValueError, match="2-D tasks"):
        figures.potential_contour(six, path, six, path)


@pytest.mark.parametrize("dim", [2, 6])
def test_trajectories_from_random_starts_colour_by_outcome(dim):
    paths = converging_paths(5, dim)
    success = np.array([True, False, True, True, False])
    fig = figures.trajectories_from_random_starts(paths, DT, success=success)
    ax = fig.axes[0]
    drawn = [line for line in ax.get_lines() if len(line.get_xdata()) == paths.shape[1]]
    assert len(drawn) == 5
    colours = [line.get_color() for line in drawn]
    assert colours == [figures.SUCCESS_COLOR if ok else figures.FAILURE_COLOR for ok in success]
    legend = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "success (3)" in legend and "failure (2)" in legend
    np.testing.assert_allclose(drawn[1].get_xdata(), paths[1, :, 0])
    if dim == 6:
        assert len(fig.axes) == 4  # 3-D path and x, y, z over time
    plain = figures.trajectories_from_random_starts(paths, DT)
    assert plain.axes[0].get_legend() is not None


def test_exploration_extent_whiskers_span_every_sample():
    rng = np.random.default_rng(2)
    distances = [np.abs(rng.normal(0.05, 0.02 / (i + 1), size=15 * 201)) for i in range(10)]
    (ax,) = figures.exploration_extent(distances).axes
    assert [tick.get_text() for tick in ax.get_xticklabels()] == [str(i) for i in range(1, 11)]
    whisker_ends = sorted(y for line in ax.get_lines() for y in line.get_ydata())
    assert whisker_ends[-1] == pytest.approx(max(d.max() for d in distances))
    assert whisker_ends[0] == pytest.approx(min(d.min() for d in distances))
    with pytest.raises(ValueError, match="finite distance"):
        figures.exploration_extent([np.array([np.nan])])


def test_comparison_figures(metrics_by_seed):
    panels = {"block_task2": {"K=8": metrics_by_seed, "K=1": {0: synthetic_records(7)}}}
    (ax, *_) = figures.success_comparison(panels).axes
    lines = lines_by_label(ax)
    assert set(lines) == {"K=8 (3 seeds)", "K=1 (1 seed)"}
    success = np.array([[r["success_rate"] for r in records] for records in metrics_by_seed.values()])
    np.testing.assert_allclose(lines["K=8 (3 seeds)"].get_ydata(), 100 * np.median(success, axis=0))
    heat = np.array([[0.2, np.nan], [0.8, 0.93]])
    (ax, _) = figures.success_heatmap(heat, [1, 8], [1.0, 10.0], title="block_task2").axes
    image = ax.get_images()[0].get_array()
    np.testing.assert_allclose(image.filled(np.nan), 100 * heat)
    assert sorted(text.get_text() for text in ax.texts) == ["20", "80", "93", "no run"]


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
        data = Path(written).read_bytes()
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
