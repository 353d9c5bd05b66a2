"""Traced programs kept on disk between processes (`jax.export`), so a warm run skips tracing.

JAX's persistent compilation cache (`runtime.configure_runtime`) saves XLA's compilation, but
every process still traces and lowers each program to find its cache key: on a 2-core CPU about
1.5 s for the certified sampler alone in a paper-scale training. `cached_program(function)` is
`jax.jit(function)` that, on the first call with given argument shapes, either loads the program
a previous process exported (deserialising takes milliseconds) or traces, exports and saves it.
The loaded program is the same StableHLO, so it computes the same bits as tracing anew (tests:
`tests/test_program_cache.py`).

A saved program is found by a SHA-256 key over everything a trace can depend on:

- the function's name and the argument tree (structure with its static nodes, e.g. a
  `SearchConfig`; every leaf's shape and dtype);
- a fingerprint of what the function closes over, where it closes over more than the package's
  code (`closure`: an engine's task, layer and sizes);
- the source of the whole `imogic_jax` package, its assets included: an edit makes new keys;
- the versions of Python, jax, jaxlib, numpy, scipy and mujoco, the backend and device count, and
  the JAX settings that change a trace (x64, the matmul precision, the PRNG implementation,
  dtype and rank promotion).

So `function` must be a pure function of its arguments, the package's code and what `closure`
fingerprints: any other value made at run time must be passed as an argument, and module state
changed at run time (a test's monkeypatch) is not seen by a program loaded from disk. Programs
live under `program_dir()` (beside JAX's cache); `IMOGIC_JAX_PROGRAM_CACHE=0` traces every
time. A file that cannot be read is exported anew; a program that cannot be exported (a custom
call JAX does not serialise, no `flatbuffers`) is traced and compiled as plain `jax.jit`, with
a warning.
"""

import functools
import hashlib
import importlib.metadata
import logging
import os
import pickle
import platform
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from imogic_jax.runtime import cache_dir

_PACKAGE = Path(__file__).resolve().parent
_VERSIONED = ("jax", "jaxlib", "numpy", "scipy", "mujoco")
_SETTINGS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_default_prng_impl", "jax_threefry_partitionable",
             "jax_numpy_dtype_promotion", "jax_numpy_rank_promotion", "jax_enable_custom_prng")
_log = logging.getLogger(__name__)


def program_dir() -> Path:
    """Where the exported programs are kept: `programs/` in the compilation cache's directory."""
    return Path(cache_dir()) / "programs"


def enabled() -> bool:
    """False when $IMOGIC_JAX_PROGRAM_CACHE is 0 (every program is traced anew)."""
    return os.environ.get("IMOGIC_JAX_PROGRAM_CACHE", "1") != "0"


@functools.cache
def source_fingerprint() -> str:
    """SHA-256 of every file of the installed `imogic_jax` package (sources and assets)."""
    digest = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            digest.update(str(path.relative_to(_PACKAGE)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.cache
def _environment() -> bytes:
    versions = [importlib.metadata.version(name) for name in _VERSIONED]
    return repr((platform.python_version(), versions, jax.default_backend(), jax.device_count())).encode()


def program_key(name: str, in_tree: Any, avals: tuple, closure: bytes = b"") -> str:
    """The key of `name`'s program for an argument tree and its leaves' (shape, dtype, weak type).

    `closure` fingerprints what the function closes over beyond the package's code.
    """
    digest = hashlib.sha256()
    for part in (name.encode(), closure, pickle.dumps(in_tree), repr(avals).encode(), source_fingerprint().encode(),
                 _environment(), repr([getattr(jax.config, setting) for setting in _SETTINGS]).encode()):
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)
    return digest.hexdigest()


def _aval(leaf: Any) -> tuple:
    aval = jax.typeof(leaf)
    return aval.shape, str(aval.dtype), aval.weak_type


def cached_program(function: Callable, *, name: str, closure: bytes = b"",
                   donate_argnums: int | tuple[int, ...] = (), custom_calls: tuple[str, ...] = ()) -> Callable:
    """`jax.jit(function)` with its traced program kept between processes (module docstring).

    The result is a `jax.jit` function: when JAX traces it for a new argument signature, it
    loads the saved program of `function` for that signature, or traces, exports and saves one,
    and calls it. Committed and uncommitted inputs (a previous call's results against fresh host
    or `jnp` values) are separate signatures, each loading its executable once.

    Args:
        function: a pure function of pytrees of arrays, whose trace depends on nothing but its
            arguments, the package's code and `closure`.
        name: what identifies it among the saved programs (and in the file names).
        closure: bytes that fingerprint whatever else `function` closes over (`fingerprint`),
            e.g. the task and settings an engine's step is built from.
        donate_argnums: as `jax.jit`'s.
        custom_calls: the FFI targets the program calls (`jax.export` refuses others); the
            process that loads it must have registered them.
    """
    if not enabled():
        return jax.jit(function, donate_argnums=donate_argnums)

    def saved_or_exported(*args):
        leaves, in_tree = jax.tree.flatten(args)
        avals = tuple(map(_aval, leaves))
        path = program_dir() / f"{name}-{program_key(name, in_tree, avals, closure)}.bin"
        try:
            try:
                exported, out_tree = _read(path)
            except Exception:  # noqa: BLE001 (absent, or a file that does not load: made anew)
                exported, out_tree = _export(function, leaves, in_tree, path, custom_calls)
        except Exception as error:  # noqa: BLE001 (a cache: any failure falls back to tracing)
            warnings.warn(f"{name}: traced in this process, not kept on disk ({type(error).__name__}: {error})",
                          stacklevel=2)
            return function(*args)
        return jax.tree.unflatten(out_tree, exported.call(*leaves))

    saved_or_exported.__name__ = name.rpartition(".")[2]
    return jax.jit(saved_or_exported, donate_argnums=donate_argnums)


def fingerprint(*values: Any) -> bytes:
    """SHA-256 of `values` pickled (NumPy arrays, MjModels, dataclasses and tuples of them)."""
    return hashlib.sha256(pickle.dumps(values)).digest()


def class_fingerprint(cls: type) -> bytes:
    """SHA-256 of the source files of `cls` and its bases.

    So a task defined outside the package (a user's subclass) changes its programs' keys when its
    code changes.
    """
    digest = hashlib.sha256()
    for base in cls.__mro__:
        module = sys.modules.get(base.__module__)
        path = getattr(module, "__file__", None)
        digest.update(f"{base.__module__}.{base.__qualname__}".encode())
        if path is not None and Path(path).is_file():
            digest.update(Path(path).read_bytes())
    return digest.digest()


def _export(function: Callable, leaves: list, in_tree: Any, path: Path,
            custom_calls: tuple[str, ...]) -> tuple[Any, Any]:
    box: dict[str, Any] = {}

    def flat(*flat_leaves):
        out_leaves, box["out_tree"] = jax.tree.flatten(function(*jax.tree.unflatten(in_tree, flat_leaves)))
        return out_leaves

    shapes = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype, weak_type=jax.typeof(leaf).weak_type) for leaf in leaves]
    allowed = [jax.export.DisabledSafetyCheck.custom_call(target) for target in custom_calls]
    exported = jax.export.export(jax.jit(flat), disabled_checks=allowed)(*shapes)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as file:  # whole files only
        pickle.dump((bytes(exported.serialize()), box["out_tree"]), file)
    os.replace(file.name, path)
    _log.debug("exported %s", path)
    return exported, box["out_tree"]


def _read(path: Path) -> tuple[Any, Any]:
    serialized, out_tree = pickle.loads(path.read_bytes())
    return jax.export.deserialize(bytearray(serialized)), out_tree
