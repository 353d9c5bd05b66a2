"""Array types and batches of host arrays.

`Array`: values that are JAX arrays under `jit` and NumPy arrays on the host; `repeated`: a
pytree repeated into a batch.
"""

from typing import Any

import jax
import numpy as np

Array = jax.Array | np.ndarray


def repeated(tree: Any, count: int) -> Any:
    """`tree` with every leaf repeated along a new leading axis of `count`, as NumPy arrays.

    On the host, so that a batch moves to a device in one transfer per leaf: stacking 1024 device
    arrays per leaf took 3 s on a 2-core CPU.
    """
    return jax.tree.map(lambda leaf: np.repeat(np.asarray(leaf)[None], count, axis=0), tree)
