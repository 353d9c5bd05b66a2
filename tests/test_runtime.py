"""configure_runtime's XLA flags: added where the user set none, the user's own value kept; the
freeze of the objects before an entry point's exit."""

import os

from imogic_jax.runtime import CPU_XLA_FLAGS, configure_runtime


def test_the_cpu_scheduler_flag_is_added_and_a_users_setting_is_kept(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    configure_runtime()
    assert os.environ["XLA_FLAGS"].split() == list(CPU_XLA_FLAGS)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=true --xla_dump_to=/tmp/x")
    configure_runtime()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_concurrency_optimized_scheduler=true --xla_dump_to=/tmp/x"


def test_freeze_before_exit_takes_every_object_out_of_the_collections():
    import gc

    from imogic_jax.runtime import freeze_before_exit

    before = gc.get_freeze_count()  # (a library may have frozen some at its import)
    try:
        freeze_before_exit()
        assert gc.get_freeze_count() > before + 10_000  # (this process's: pytest's, JAX's, MuJoCo's objects)
    finally:
        gc.unfreeze()
