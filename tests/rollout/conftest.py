"""Shared set-up of the rollout tests: the point-mass task and its parameter sets.

Every engine is built through `make_rollout`, whose cache shares compiled functions between
tests. The free-motion and contact-rich sets have the same batch size and number of mixture
components, so that the task compiles once per engine.
"""

import numpy as np
import pytest

from tests.rollout.point_mass import PointMass
from tests.rollout.rollout_helpers import BATCH, NUM_COMPONENTS, spring_dampers


@pytest.fixture(scope="session")
def point_mass_task() -> PointMass:
    return PointMass(horizon=100)  # 1 s


@pytest.fixture(scope="session")
def free_inputs():
    """Soft, overdamped policies with two mixture components each, started at rest far left of
    the obstacles, so that in 1 s they approach without touching anything."""
    rng = np.random.default_rng(0)
    stiffness = 10 ** rng.uniform(0.3, 1.0, size=(BATCH, 2))
    params = spring_dampers(
        stiffness, mass=1.0, damping_ratio=2.0, num_components=NUM_COMPONENTS, rng=rng
    )
    initial_qpos = rng.uniform([-0.45, -0.3], [-0.3, 0.3], size=(BATCH, 2))
    return params, initial_qpos


@pytest.fixture(scope="session")
def contact_inputs():
    """Axis-aligned spring-dampers (inactive mixture components) from starts left of the
    channel, at various heights: laterally soft ones arrive misaligned and stay on the face
    beside the entrance."""
    rng = np.random.default_rng(0)
    stiffness = np.stack(
        [10 ** rng.uniform(1.5, 3.0, BATCH), 10 ** rng.uniform(0.5, 3.0, BATCH)], axis=1
    )
    params = spring_dampers(stiffness, mass=1.0, num_components=NUM_COMPONENTS)
    initial_qpos = np.stack([np.zeros(BATCH), rng.uniform(-0.15, 0.15, BATCH)], axis=1)
    return params, initial_qpos


@pytest.fixture(autouse=True)
def _mujoco_log_outside_the_repository(tmp_path, monkeypatch):
    # MuJoCo appends its warnings (those of the divergence tests) to ./MUJOCO_LOG.TXT.
    monkeypatch.chdir(tmp_path)
