"""`python -m imogic_jax.executor`: the executor's command line (`imogic_jax.cli.execute`)."""

from imogic_jax.cli.execute import main

if __name__ == "__main__":
    main()
