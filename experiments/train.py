"""`python -m experiments.train` from a checkout: the same entry point as `imogic-train`."""

from imogic_jax.cli.train import main

if __name__ == "__main__":
    main()
