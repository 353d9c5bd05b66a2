"""The MuJoCo Warp engine against the native one, on Warp's CPU kernels (the same program a GPU
runs, some 400 physics steps/s here): block contact outcomes, the peg's arm, divergence,
allocation limits and a missing warp-lang."""

import copy
from types import MappingProxyType

import jax
import numpy as np
import pytest
from mujoco.mjx import warp as mjx_warp

from imogic_jax.rollout import Layer, make_rollout, stability_report
from imogic_jax.rollout.warp_engine import WarpCapacityError
from imogic_jax.tasks import make_task
from tests.rollout.rollout_helpers import block_contact_set, peg_insertion_set, success_agreement

BATCH = 16
# As for MJX (test_block.py): outcomes near the 10 mm threshold may flip between float32 and
# float64 physics, so 14 of 16 are required.
MIN_AGREEMENT = 14 / 16
PEG_BATCH, PEG_HORIZON = 4, 20


def run(task, backend, params, initial_qpos, **options):
    fn = make_rollout(task, backend=backend, num_rollouts=len(initial_qpos), **options)
    return jax.block_until_ready(fn(params, initial_qpos))


@pytest.fixture(scope="module")
def block():
    return make_task("block_task1")


@pytest.fixture(scope="module")
def contact_inputs(block):
    return block_contact_set(block, np.random.default_rng(0), BATCH)


@pytest.fixture(scope="module")
def contact_results(block, contact_inputs):
    return {backend: run(block, backend, *contact_inputs) for backend in ("native", "warp")}


def test_warp_agrees_with_native_on_block_contact_outcomes(contact_results):
    native, warp = contact_results["native"], contact_results["warp"]
    agreement = success_agreement(native, warp)
    print(f"block task 1 contact set, Warp vs native: success agreement {agreement:.3f} "
          f"(native {int(native.success.sum())}, Warp {int(warp.success.sum())} successes)")
    assert agreement >= MIN_AGREEMENT
    assert 0 < np.sum(native.success) < BATCH
    assert not np.any(warp.diverged)
    assert stability_report(warp, tolerance=1e-3).num_energy_increase == 0
    # Before the first contact (0.1 s) the trajectories agree to float32 rounding.
    np.testing.assert_allclose(warp.s[:, :10], native.s[:, :10], atol=1e-5)


def test_warp_runs_the_peg_arm_like_native():
    task = make_task("peg_in_hole")
    inputs = peg_insertion_set(task, np.random.default_rng(0), PEG_BATCH)
    native = run(task, "native", *inputs, horizon=PEG_HORIZON)
    warp = run(task, "warp", *inputs, horizon=PEG_HORIZON)
    # Free motion of the 7-DOF arm: its Jacobians, inertia and bias forces read from Warp's fields.
    np.testing.assert_allclose(warp.s, native.s, atol=1e-4)
    np.testing.assert_allclose(warp.lyapunov, native.lyapunov, rtol=1e-3)
    np.testing.assert_allclose(warp.total_return, native.total_return, rtol=1e-3)


def test_warp_flags_and_isolates_a_diverged_rollout(block, contact_inputs, contact_results):
    params, initial_qpos = contact_inputs
    bad = jax.tree.map(np.copy, params)
    bad.base_damping[5, 0, 0] = np.nan
    result = run(block, "warp", bad, initial_qpos)
    np.testing.assert_array_equal(result.diverged, np.arange(BATCH) == 5)
    assert result.total_return[5] == -np.inf and not result.success[5]
    others = np.arange(BATCH) != 5
    np.testing.assert_allclose(result.total_return[others], contact_results["warp"].total_return[others], rtol=1e-6)


def test_warp_raises_when_contacts_overflow_its_allocation(block, contact_inputs):
    cramped = copy.copy(block)
    cramped.warp_capacity = MappingProxyType({"contacts": 1, "rows": 64})
    params, initial_qpos = jax.tree.map(lambda leaf: leaf[:4], contact_inputs)
    with pytest.raises(WarpCapacityError, match=r"contacts of 4 for the worlds of a device.*warp_capacity"):
        run(cramped, "warp", params, initial_qpos, layer=Layer(gate=False))


def test_warp_without_warp_lang_is_a_clear_error(block, monkeypatch):
    monkeypatch.setattr(mjx_warp, "WARP_INSTALLED", False)
    with pytest.raises(RuntimeError, match=r"backend=warp is not available: .*pip install imogic_jax\[warp\]"):
        make_rollout(block, backend="warp", num_rollouts=3)


def test_the_readings_forward_without_contacts_gives_the_rollouts_of_the_full_forward(block, contact_inputs,
                                                                                        monkeypatch):
    """The forward after the substeps skips collision and the solve; the next step computes both
    again from the state, so the rollouts are those of the full forward, to the bit."""
    from imogic_jax.rollout import warp_engine

    params, initial_qpos = jax.tree.map(lambda leaf: leaf[:4], contact_inputs)
    params = jax.tree.map(lambda leaf: np.asarray(leaf, np.float32), params)
    qpos = np.asarray(initial_qpos, np.float32)
    options = {"num_rollouts": 4, "horizon": 30, "decimation": 1, "layer": Layer()}
    smooth, usage = jax.block_until_ready(warp_engine.WarpRollout(block, **options).compiled(params, qpos))
    assert np.max(usage.rows) > 0  # a block met the table within the horizon: the solve had work
    monkeypatch.setattr(warp_engine, "_NO_CONTACTS_OR_CONSTRAINTS", 0)
    full, _ = jax.block_until_ready(warp_engine.WarpRollout(block, **options).compiled(params, qpos))
    for name, a, b in zip(full._fields, smooth, full, strict=True):
        if name != "reward_terms":
            np.testing.assert_array_equal(a, b, err_msg=name)
    for term in full.reward_terms:
        np.testing.assert_array_equal(smooth.reward_terms[term], full.reward_terms[term], err_msg=term)
