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
