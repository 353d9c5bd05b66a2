"""The array type of values that are JAX arrays under `jit` and NumPy arrays on the host."""

import jax
import numpy as np

Array = jax.Array | np.ndarray
