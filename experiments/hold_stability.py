"""`python -m experiments.hold_stability` from a checkout: `imogic-hold-stability`."""

import sys

from imogic_jax.cli.hold_stability import main

if __name__ == "__main__":
    sys.exit(main())
