"""`Readings` of the native Batch and of MJX agree with those of one MjData."""

import jax
import mujoco
import mujoco.batch
import numpy as np
import pytest
from mujoco import mjx

from imogic_jax.rollout.mjx_engine import readings_from_mjx
from imogic_jax.rollout.readings import BatchReader
from imogic_jax.tasks import make_task
from imogic_jax.tasks.base import readings_from_mjdata

NUM_STATES = 6


def random_states(task, rng):
    qpos = task.sample_initial_qpos(rng, NUM_STATES)
    qvel = rng.normal(scale=0.5, size=(NUM_STATES, task.model.nv))
    return qpos, qvel


def reference(task, qpos, qvel):
    data = mujoco.MjData(task.model)
    readings = []
    for q, v in zip(qpos, qvel, strict=True):
        data.qpos[:], data.qvel[:] = q, v
        readings.append(readings_from_mjdata(task.model, data, task.site_id))
    return jax.tree.map(lambda *x: np.stack(x), *readings)


def get_task(name, point_mass_task):
    return point_mass_task if name == "point_mass" else make_task(name)


@pytest.fixture(scope="module", params=["point_mass", "block_task1", "peg_in_hole"])
def task(request, point_mass_task):
    return get_task(request.param, point_mass_task)


# The peg's MJX readings are covered by its MJX-native rollout comparison (test_peg.py).
@pytest.fixture(scope="module", params=["point_mass", "block_task1"])
def planar_task(request, point_mass_task):
    return get_task(request.param, point_mass_task)


def test_batch_reader_matches_mjdata(task):
    qpos, qvel = random_states(task, np.random.default_rng(0))
    batch = mujoco.batch.Batch(task.model, nsim=NUM_STATES, nthread=1)
    reader = BatchReader(task.model, batch, task.site_id, task.body_id)  # binds before a call
    batch.bind("qpos")[:], batch.bind("qvel")[:] = qpos, qvel
    batch.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
    readings = reader()
    expected = reference(task, qpos, qvel)
    for name, value, want in zip(readings._fields, readings, expected, strict=True):
        np.testing.assert_allclose(value, want, rtol=1e-12, atol=1e-12, err_msg=name)


def test_mjx_readings_match_mjdata(planar_task):
    task = planar_task
    qpos, qvel = random_states(task, np.random.default_rng(1))
    model = mjx.put_model(task.model)
    template = mjx.make_data(model)

    def read(q, v):
        data = template.replace(qpos=q, qvel=v)
        return readings_from_mjx(model, data, task.site_id, task.body_id)

    readings = jax.jit(jax.vmap(read))(qpos, qvel)
    expected = reference(task, qpos, qvel)
    for name, value, want in zip(readings._fields, readings, expected, strict=True):
        np.testing.assert_allclose(value, want, rtol=1e-5, atol=1e-6, err_msg=name)
