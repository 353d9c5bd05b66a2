"""Shared set-up of the rollout tests: the point-mass tasks and their parameter sets.

Every engine is built through `make_rollout`, whose cache shares compiled functions between
tests; batch sizes and horizons are fixed here so that each task compiles once per engine.
"""

import numpy as np
import pytest
from point_mass import PointMass
from rollout_helpers import spring_dampers

FREE_BATCH = 8
CONTACT_BATCH = 16


@pytest.fixture(scope="session")
def free_task() -> PointMass:
    return PointMass(obstacles=False, horizon=100)  # 1 s


@pytest.fixture(scope="session")
def contact_task() -> PointMass:
    return PointMass(obstacles=True, horizon=100)


@pytest.fixture(scope="session")
def free_inputs():
    """8 stable policies with two mixture components each, started at rest around the goal."""
    rng = np.random.default_rng(0)
    stiffness = 10 ** rng.uniform(1.0, 2.5, size=(FREE_BATCH, 2))
    params = spring_dampers(stiffness, mass=1.0, num_components=2, rng=rng)
    initial_qpos = rng.uniform([0.15, -0.15], [0.55, 0.15], size=(FREE_BATCH, 2))
    return params, initial_qpos


@pytest.fixture(scope="session")
def contact_inputs():
    """16 axis-aligned spring-dampers from starts left of the channel, at various heights:
    soft-laterally ones arrive misaligned and stay on the face beside the entrance."""
    rng = np.random.default_rng(0)
    stiffness = np.stack(
        [10 ** rng.uniform(1.5, 3.0, CONTACT_BATCH), 10 ** rng.uniform(0.5, 3.0, CONTACT_BATCH)],
        axis=1,
    )
    params = spring_dampers(stiffness, mass=1.0)
    initial_qpos = np.stack(
        [np.zeros(CONTACT_BATCH), rng.uniform(-0.15, 0.15, CONTACT_BATCH)], axis=1
    )
    return params, initial_qpos


@pytest.fixture(autouse=True)
def _mujoco_log_outside_the_repository(tmp_path, monkeypatch):
    # MuJoCo appends its warnings (those of the divergence tests) to ./MUJOCO_LOG.TXT.
    monkeypatch.chdir(tmp_path)


def optional_task(name: str):
    """The registry's task `name`, or a skip while its module is missing or does not import."""
    from imogic_jax.tasks import make_task

    try:
        return make_task(name)
    except (ImportError, AttributeError) as error:
        pytest.skip(f"{name} is not available yet: {error}")
