"""exploration.npz (the paper's Fig. 8a): iterations are appended, a repeated iteration (a resume)
replaces its paths, and what np.load reads back is what was written."""

import numpy as np

from imogic_jax.training.artifacts import EXPLORATION_FILE, EXPLORATION_ITERATIONS, add_exploration, load_exploration


def _paths(rng: np.random.Generator) -> dict[int, np.ndarray]:
    return {seed: rng.normal(size=(3, 5, 2)).astype(np.float32) for seed in (0, 7)}


def test_iterations_are_appended_and_a_repeated_one_replaces_its_paths(tmp_path):
    rng = np.random.default_rng(0)
    first, second, repeated = _paths(rng), _paths(rng), _paths(rng)
    add_exploration(tmp_path, 1, first)
    add_exploration(tmp_path, 2, second)
    add_exploration(tmp_path, 2, repeated)  # a resume running iteration 2 again
    add_exploration(tmp_path, EXPLORATION_ITERATIONS + 1, first)  # past the recorded iterations
    with np.load(tmp_path / EXPLORATION_FILE) as stored:
        assert sorted(stored.files) == ["seed0_iteration1", "seed0_iteration2", "seed7_iteration1",
                                        "seed7_iteration2"]
    by_seed = load_exploration(tmp_path)
    for seed in (0, 7):
        assert len(by_seed[seed]) == 2
        np.testing.assert_array_equal(by_seed[seed][0], first[seed])
        np.testing.assert_array_equal(by_seed[seed][1], repeated[seed])


def test_the_final_evaluation_runs_on_the_fewest_groups_with_the_numbers_of_the_whole_batch():
    import jax

    from imogic_jax import search
    from imogic_jax.rollout import make_rollout
    from imogic_jax.tasks import make_task
    from imogic_jax.training.artifacts import rollouts_from_starts

    task = make_task("block_task2")
    deploy = search.mean_params(search.init_uninformative(search.SearchConfig(num_components=2, dim=task.dim),
                                                         stiffness=10.0, damping=5.0))
    training = make_rollout(task, backend="native", num_rollouts=6, group_size=3, horizon=task.timing.horizon)

    class Untouched:  # training's engine of two groups: the evaluation must not need its second
        num_rollouts, group_size = training.num_rollouts, training.group_size

        def __call__(self, *_):
            raise AssertionError("the whole batch was rolled out for three starts")

    evaluated = rollouts_from_starts(task, deploy, backend="native", num_random_starts=2, seed=3, reuse=Untouched())
    starts = np.concatenate([task.initial_qpos()[None], task.sample_initial_qpos(np.random.default_rng(3), 2)])
    whole = training(jax.tree.map(lambda leaf: np.repeat(np.asarray(leaf)[None], 6, axis=0), deploy),
                     np.concatenate([starts, np.repeat(starts[:1], 3, axis=0)]))
    for got, expected in zip(jax.tree.leaves(evaluated), jax.tree.leaves(whole), strict=True):
        np.testing.assert_array_equal(got, np.asarray(expected)[:3])
