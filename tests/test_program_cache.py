"""Programs kept between processes (`imogic_jax.program_cache`): the same bits as tracing anew,
a new key for anything a trace depends on, and a fall-back to tracing where a file is bad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from imogic_jax import policy, program_cache, search
from tests.rollout.rollout_helpers import spring_dampers


@pytest.fixture
def program_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("IMOGIC_JAX_CACHE", str(tmp_path))
    monkeypatch.delenv("IMOGIC_JAX_PROGRAM_CACHE", raising=False)
    return tmp_path / "programs"


def small_search(num_samples=6):
    config = search.SearchConfig(num_components=2, dim=2, num_samples=num_samples, num_elites=2,
                                 stability="continuous")
    return search.init_uninformative(config, stiffness=100.0, damping=20.0), search.make_params()


def test_a_loaded_program_computes_the_bits_of_a_fresh_trace(program_dir):
    state, params = small_search()
    key = jax.random.PRNGKey(3)
    traced = jax.jit(search.ask)(key, state, params)
    exported = program_cache.cached_program(search.ask, name="ask")(key, state, params)
    assert len(list(program_dir.glob("ask-*.bin"))) == 1
    loaded = program_cache.cached_program(search.ask, name="ask")(key, state, params)  # a new process's view
    for first, second, third in zip(jax.tree.leaves(traced), jax.tree.leaves(exported), jax.tree.leaves(loaded),
                                    strict=True):
        np.testing.assert_array_equal(first, second)
        np.testing.assert_array_equal(first, third)
    assert jax.tree.structure(loaded) == jax.tree.structure(traced)


def test_shapes_static_structure_and_dtypes_make_new_keys():
    state, params = small_search()
    leaves, tree = jax.tree.flatten((state, params))
    avals = tuple(program_cache._aval(leaf) for leaf in leaves)
    key = program_cache.program_key("ask", tree, avals)
    assert program_cache.program_key("ask", tree, avals) == key
    assert program_cache.program_key("tell", tree, avals) != key
    other_state, _ = small_search(num_samples=7)  # only the static SearchConfig differs
    assert jax.tree.leaves(other_state)[0].shape == leaves[0].shape
    assert program_cache.program_key("ask", jax.tree.structure((other_state, params)), avals) != key
    as_double = tuple((shape, "float64" if dtype == "float32" else dtype, weak) for shape, dtype, weak in avals)
    assert program_cache.program_key("ask", tree, as_double) != key
    with jax.numpy_rank_promotion("raise"):  # a JAX setting that changes what a trace accepts
        assert program_cache.program_key("ask", tree, avals) != key


def test_a_bad_file_is_exported_anew_and_disabling_traces_every_time(program_dir, monkeypatch):
    params = spring_dampers(np.full((4, 2), 100.0), mass=1.0, num_components=1)
    expected = np.asarray(jax.jit(jax.vmap(policy.is_stable))(params))
    stable = jax.vmap(policy.is_stable)
    program_cache.cached_program(stable, name="stable")(params)
    (path,) = program_dir.glob("stable-*.bin")
    path.write_bytes(b"not a program")
    np.testing.assert_array_equal(program_cache.cached_program(stable, name="stable")(params), expected)
    assert path.stat().st_size > 100  # replaced by a whole program
    monkeypatch.setenv("IMOGIC_JAX_PROGRAM_CACHE", "0")
    np.testing.assert_array_equal(program_cache.cached_program(stable, name="other")(params), expected)
    assert not list(program_dir.glob("other-*.bin"))


@pytest.mark.usefixtures("program_dir")
def test_a_program_that_cannot_be_exported_runs_traced_with_a_warning(monkeypatch):
    def refuse(*_args, **_kwargs):
        raise ValueError("no serialisation here")

    monkeypatch.setattr(jax.export, "export", refuse)
    double = program_cache.cached_program(lambda x: 2.0 * x, name="tests.double")
    with pytest.warns(UserWarning, match="double: traced in this process.*no serialisation here"):
        np.testing.assert_array_equal(double(jnp.arange(3.0)), [0.0, 2.0, 4.0])


def test_donation_and_the_closure_fingerprint(program_dir):
    def add(x, y):
        return x + y

    x, y = jnp.arange(3.0), jnp.ones(3)
    result = program_cache.cached_program(add, name="add", donate_argnums=(0,))(x, y)
    np.testing.assert_array_equal(result, [1.0, 2.0, 3.0])
    assert x.is_deleted()  # donated, as with jax.jit
    program_cache.cached_program(add, name="add", closure=program_cache.fingerprint("other settings"))(
        jnp.arange(3.0), y)
    assert len(list(program_dir.glob("add-*.bin"))) == 2  # what the function closes over is part of the key
    assert program_cache.fingerprint(np.arange(3)) == program_cache.fingerprint(np.arange(3))
    assert program_cache.fingerprint(np.arange(3)) != program_cache.fingerprint(np.arange(4))


def test_a_class_fingerprint_follows_its_code_and_its_bases(tmp_path, monkeypatch):
    import importlib
    import sys

    module = tmp_path / "user_task.py"
    module.write_text("from imogic_jax.tasks.peg import PegInHole\n\nclass MyPeg(PegInHole):\n    gain = 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    first = program_cache.class_fingerprint(importlib.import_module("user_task").MyPeg)
    module.write_text("from imogic_jax.tasks.peg import PegInHole\n\nclass MyPeg(PegInHole):\n    gain = 2.0\n")
    del sys.modules["user_task"]
    assert program_cache.class_fingerprint(importlib.import_module("user_task").MyPeg) != first
    from imogic_jax.tasks.peg import PegInHole

    assert program_cache.class_fingerprint(PegInHole) == program_cache.class_fingerprint(PegInHole)
    assert program_cache.class_fingerprint(PegInHole) != first
