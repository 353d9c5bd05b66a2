"""How the engines split a batch over this process's devices: a 1-D mesh, padded to divide.

`sharding` (the training config's key of that name) chooses:
- `auto`: split over the local devices when there are several; one device runs the plain program.
- `always`: split also over a single device (the sharded program on one device: to check that
  it gives the same numbers as the plain one, at the same speed).
- `never`: the plain program on the default device, whatever the device count.

A batch that the devices do not divide is padded with copies of its first part, whose results
are dropped; a batch with fewer parts than devices runs unsplit, with a warning.
"""

import warnings
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

BATCH_AXIS = "batch"
SHARDING = ("auto", "always", "never")


def check_sharding(sharding: str) -> str:
    """`sharding` itself if it is one of `SHARDING`; raises ValueError naming the choices."""
    if sharding not in SHARDING:
        raise ValueError(f"unknown sharding {sharding!r}; choose one of {SHARDING}")
    return sharding


def batch_mesh(num_parts: int, what: str, sharding: str = "auto") -> jax.sharding.Mesh | None:
    """A 1-D mesh of the local devices to split `num_parts` parts over, or None: no split.

    None with `sharding=never`, with one device under `auto`, and (with a warning naming `what`)
    when there are fewer parts than devices.
    """
    devices = jax.local_devices()
    if check_sharding(sharding) == "never" or (sharding == "auto" and len(devices) == 1):
        return None
    if num_parts < len(devices):
        warnings.warn(f"{what}: {num_parts} are too few to split over {len(devices)} devices; running on one",
                      stacklevel=3)
        return None
    return jax.sharding.Mesh(np.array(devices), (BATCH_AXIS,))


def padded_size(num_parts: int, mesh: jax.sharding.Mesh | None) -> int:
    """`num_parts` rounded up to a multiple of the mesh's devices (itself without a mesh)."""
    if mesh is None:
        return num_parts
    return -(-num_parts // mesh.size) * mesh.size


def jit_split(function: Callable[..., Any], mesh: jax.sharding.Mesh | None, *, num_split: int,
              num_replicated: int = 0, **jit_options: Any) -> Callable[..., Any]:
    """`jax.jit` of `function` with the leading axis of its arguments and results split over `mesh`.

    Each device runs `function` on its consecutive rows (`jax.shard_map`): the rows must divide
    over the devices (`padded_size`), and every result must lead with the batch axis. The first
    `num_split` arguments are split, the `num_replicated` after them go whole to every device.
    The shardings are declared and every input is put in place before the call, so inputs from
    anywhere (NumPy, one device, the last call's results) run the same compiled program.
    Without a mesh, `jax.jit(function)`. `jit_options` go to `jax.jit` (e.g. `donate_argnums`).
    """
    if mesh is None:
        return jax.jit(function, **jit_options)
    rows = jax.sharding.NamedSharding(mesh, jax.P(BATCH_AXIS))
    whole = jax.sharding.NamedSharding(mesh, jax.P())

    def split(*args):
        in_specs = (jax.P(BATCH_AXIS),) * num_split + (jax.P(),) * num_replicated
        # No collectives: every device's program is the unsplit one on its rows, so the check of
        # which values vary over the mesh (which MJX's internal branches do not pass) is off.
        return jax.shard_map(function, mesh=mesh, in_specs=in_specs, out_specs=jax.P(BATCH_AXIS),
                             check_vma=False)(*args)

    in_shardings = (rows,) * num_split + (whole,) * num_replicated
    program = jax.jit(split, in_shardings=in_shardings, out_shardings=rows, **jit_options)

    def placed(*args):
        # jit refuses an input committed elsewhere (e.g. to one device, as a loaded program's
        # results are, `program_cache`); putting it in place first moves it (a no-op when it is).
        return program(*jax.device_put(args, in_shardings))

    return placed
