"""`python -m experiments.report` from a checkout: the same entry point as `imogic-report`."""

import sys

from imogic_jax.cli.report import main

if __name__ == "__main__":
    sys.exit(main())
