"""The native engine's C++ kernel: MuJoCo's C batch called from inside an XLA program.

`native_kernel.cc` defines two XLA FFI handlers (`READ_TARGET`, `STEP_TARGET`) over a `Kernel`,
one `mjBatch` of MuJoCo's batch API (mjbatch.h, MuJoCo 4.2) on MuJoCo's thread pool. It is built on first
use with the machine's C++ compiler ($CXX, else c++, g++ or clang++) against the headers of the
installed `mujoco` and `jaxlib` wheels, into `kernel_dir()` beside JAX's compilation cache, under
a key of its source, the two versions and the compiler; later processes load the built library
(a build takes a few seconds, once). `kernel_unavailable()` says why it cannot be built here
(no compiler, a platform other than Linux), which `backend=auto` reads to pick the per-step
loop instead.
"""

import ctypes
import functools
import hashlib
import importlib.metadata
import os
import shutil
import subprocess
import sys
import tempfile
import weakref
from collections.abc import Sequence
from pathlib import Path

import jax
import mujoco
import mujoco.batch
import numpy as np

from imogic_jax.runtime import cache_dir

SOURCE = Path(__file__).with_name("native_kernel.cc")
READ_TARGET = "imogic_native_read"
STEP_TARGET = "imogic_native_step"
_ERROR_SIZE = 512
_FLAGS = ("-O2", "-std=c++17", "-shared", "-fPIC")


class KernelUnavailableError(RuntimeError):
    """The kernel cannot be built or loaded on this machine; the message says why and what to do."""


def kernel_dir() -> Path:
    """Where built kernels are kept: `kernels/` in the compilation cache's directory."""
    return Path(cache_dir()) / "kernels"


def _compiler() -> str:
    for candidate in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if candidate and shutil.which(candidate):
            return str(shutil.which(candidate))
    raise KernelUnavailableError("the native engine's kernel needs a C++17 compiler: none of $CXX, c++, g++ or "
                                 "clang++ is on PATH (install g++, or set CXX); backend=native_loop runs without one")


def _mujoco_library() -> Path:
    package = Path(mujoco.__file__).parent
    found = sorted(package.glob("libmujoco.so.*"))
    if not found:
        raise KernelUnavailableError(f"the native engine's kernel links MuJoCo's shared library, and the mujoco "
                                     f"wheel in {package} has no libmujoco.so.* (backend=native_loop runs here)")
    return found[0]


def _library() -> ctypes.CDLL:
    """The built kernel, loaded, with its FFI targets registered with JAX (once per process)."""
    loaded = _load()
    if isinstance(loaded, KernelUnavailableError):
        raise loaded
    return loaded


@functools.cache
def _load() -> ctypes.CDLL | KernelUnavailableError:
    """The loaded kernel, or why it cannot be had: a failed build is not tried again in this process."""
    try:
        return _built_and_loaded()
    except KernelUnavailableError as error:
        return error


def _built_and_loaded() -> ctypes.CDLL:
    if not sys.platform.startswith("linux"):
        raise KernelUnavailableError(f"the native engine's kernel is built on Linux only, not {sys.platform}; "
                                     "backend=native_loop runs here")
    compiler, library = _compiler(), _mujoco_library()
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
    flags = [*_FLAGS, f"-I{jax.ffi.include_dir()}", f"-I{library.parent / 'include'}", f"-L{library.parent}",
             f"-l:{library.name}", f"-Wl,-rpath,{library.parent}"]
    key = hashlib.sha256(b"\0".join([SOURCE.read_bytes(), importlib.metadata.version("mujoco").encode(),
                                     importlib.metadata.version("jaxlib").encode(), compiler.encode(),
                                     version.encode(), *(flag.encode() for flag in flags)])).hexdigest()[:16]
    built = kernel_dir() / f"native_kernel-{key}.so"
    if not built.exists():
        _build([compiler, str(SOURCE), *flags], built)
    lib = ctypes.CDLL(str(built))
    lib.imogic_native_create.restype = ctypes.c_void_p
    lib.imogic_native_create.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                         ctypes.POINTER(ctypes.c_char_p), ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.imogic_native_destroy.argtypes = [ctypes.c_void_p]
    lib.imogic_native_total.argtypes = [ctypes.c_void_p]
    lib.imogic_native_reset.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.imogic_native_status.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.imogic_native_error.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.imogic_native_error.restype = ctypes.c_char_p
    for target in (READ_TARGET, STEP_TARGET):
        jax.ffi.register_ffi_target(target, jax.ffi.pycapsule(getattr(lib, target)), platform="cpu")
    return lib


def _build(command: list[str], built: Path) -> None:
    built.parent.mkdir(parents=True, exist_ok=True)
    print(f"imogic_jax: building the native engine's kernel (once per installation) into {built.parent}",
          file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(dir=built.parent) as scratch:  # whole files only, as two processes may build
        output = Path(scratch) / built.name
        command = [*command, "-o", str(output)]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode:
            raise KernelUnavailableError(f"building the native engine's kernel failed ({' '.join(command)}):\n"
                                         f"{result.stderr[-3000:]}\nbackend=native_loop runs without it")
        os.replace(output, built)


def kernel_unavailable() -> str | None:
    """Why the kernel cannot be built or loaded here, or None when it can (building it if needed)."""
    try:
        _library()
    except KernelUnavailableError as error:
        return str(error)
    return None


class Kernel:
    """One MuJoCo batch of `nsim` simulations of `model` that compiled programs step.

    `address` is what the FFI handlers take (two uint32 words); `reset` puts every simulation at
    rest at its start before a rollout. Not to be used by two rollouts at once.
    """

    def __init__(self, model: mujoco.MjModel, *, nsim: int, nstep: int, fields: Sequence[str]):
        self._lib = lib = _library()
        self.model, self.nsim = model, nsim  # the model stays alive while the batch runs on its copy
        names = (ctypes.c_char_p * len(fields))(*(name.encode() for name in fields))
        error = ctypes.create_string_buffer(_ERROR_SIZE)
        handle = lib.imogic_native_create(model._address, nsim, os.cpu_count() or 1, nstep, names, len(fields),
                                          error, _ERROR_SIZE)
        if not handle:
            raise RuntimeError(f"MuJoCo could not make a batch of {nsim} simulations: {error.value.decode()}")
        self._handle = handle
        self._finalizer = weakref.finalize(self, lib.imogic_native_destroy, handle)
        self.size = lib.imogic_native_total(handle)  # values of the fields per simulation
        self.address = np.array([handle & 0xFFFFFFFF, handle >> 32], np.uint32)

    def reset(self, qpos: np.ndarray) -> None:
        """Every simulation at rest at `qpos` (nsim, nq), float64, its position and velocity stages computed."""
        qpos = np.ascontiguousarray(qpos, np.float64)
        assert qpos.shape == (self.nsim, self.model.nq), qpos.shape
        if self._lib.imogic_native_reset(self._handle, qpos.ctypes.data):
            ids = np.array([sim for sim in range(self.nsim) if self._lib.imogic_native_status(self._handle, sim)])
            raise mujoco.batch.SimulationError(ids, self._lib.imogic_native_error(self._handle, int(ids[0])).decode(),
                                               self.nsim)
