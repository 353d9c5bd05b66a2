"""The library's declared surface and its layers: a cheap `import imogic_jax` with every public
name, modules that import on their own, imports that only point down, a wheel list that names
every package, and configuration files that agree with the dataclasses' defaults."""

import ast
import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from omegaconf import OmegaConf

import imogic_jax

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "imogic_jax"
MODULES = sorted(
    ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
    for path in PACKAGE.rglob("*.py")
)
# Layers from the bottom; a module may import only from its own layer or those below.
LAYERS = (
    ("imogic_jax.arrays", "imogic_jax.validation", "imogic_jax.runtime", "imogic_jax.symmetric_eigenvalues",
     "imogic_jax.small_cholesky", "imogic_jax.small_lu", "imogic_jax.program_cache"),
    ("imogic_jax.policy", "imogic_jax.distributions", "imogic_jax.impedance_design", "imogic_jax.hold",
     "imogic_jax.passivity", "imogic_jax.search", "imogic_jax.deployment",
     "imogic_jax.baselines.vices_action", "imogic_jax.baselines.vices_config"),
    ("imogic_jax.tasks", "imogic_jax.initialization"),
    ("imogic_jax.rollout",),
    ("imogic_jax.training", "imogic_jax.executor", "imogic_jax.baselines"),
    ("imogic_jax.cli", "imogic_jax", "imogic_jax.executor.__main__"),
)


def layer_of(module: str) -> int:
    matches = [(len(prefix), index) for index, names in enumerate(LAYERS) for prefix in names
               if module == prefix or module.startswith(prefix + ".")]
    assert matches, f"{module} is in no layer of LAYERS"
    return max(matches)[1]


def imported_modules(module: str) -> set[str]:
    path = REPO / Path(*module.split("."))
    source = (path / "__init__.py" if path.is_dir() else path.with_suffix(".py")).read_text()
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            submodules = {f"{node.module}.{alias.name}" for alias in node.names} & set(MODULES)
            found |= submodules or {node.module}  # `from imogic_jax import policy` imports policy
    return {name for name in found if name.split(".")[0] == "imogic_jax" and name in MODULES}


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_public_api_lists_every_name_and_each_resolves():
    assert imogic_jax.__version__
    for name in ("IMogicParams", "wrench", "weights", "potential", "lyapunov", "is_stable", "SearchConfig",
                 "SearchState", "make_params", "init_uninformative", "init_informative", "ask", "tell",
                 "make_task", "make_rollout", "load_policy", "TrainConfig", "train"):
        assert name in imogic_jax.__all__, name
    for name in imogic_jax.__all__:
        assert getattr(imogic_jax, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = imogic_jax.nothing


def test_importing_the_package_loads_no_heavy_dependency():
    result = run_python(
        "import sys, time; tick = time.perf_counter(); import imogic_jax; elapsed = time.perf_counter() - tick; "
        "heavy = [m for m in ('jax', 'mujoco', 'mujoco.mjx', 'hydra', 'orbax', 'matplotlib') if m in sys.modules]; "
        "print(elapsed, heavy)"
    )
    assert result.returncode == 0, result.stderr
    elapsed, heavy = result.stdout.split(maxsplit=1)
    assert heavy.strip() == "[]" and float(elapsed) < 1.0, result.stdout


# Imports each module given in a child forked from an interpreter that holds no imogic_jax module,
# only the third-party packages that nearly every module needs (about 1 s of the 1.3 s that an
# interpreter of its own would cost each module); prints each module's error, or nothing.
IMPORT_EACH_IN_A_FORK = """
import os, sys, traceback
import jax, mujoco, numpy
assert not [name for name in sys.modules if name.startswith("imogic_jax")]
for module in sys.argv[1:]:
    read, write = os.pipe()
    if os.fork() == 0:
        os.close(read)
        try:
            __import__(module)
        except BaseException:
            os.write(write, f"{module}: {traceback.format_exc().strip().splitlines()[-1]}\\n".encode())
            os._exit(1)
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as errors:
        sys.stdout.write(errors.read())
    os.wait()
"""


def test_every_module_imports_on_its_own_in_a_fresh_interpreter():
    result = subprocess.run([sys.executable, "-c", IMPORT_EACH_IN_A_FORK, *MODULES], cwd=REPO, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    assert not result.stdout, result.stdout


def test_imports_only_point_down():
    upward = [(module, target) for module in MODULES for target in imported_modules(module)
              if layer_of(target) > layer_of(module)]
    assert not upward, upward
    tasks = [module for module in MODULES if module.startswith("imogic_jax.tasks")]
    for module in tasks:
        assert not {t for t in imported_modules(module) if t.startswith(("imogic_jax.rollout", "imogic_jax.training"))}


def test_the_wheel_lists_every_package_and_the_configuration():
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = {".".join(path.parent.relative_to(REPO).parts) for path in PACKAGE.rglob("__init__.py")}
    assert set(setuptools["packages"]) == packages | {"imogic_jax.conf"}
    assert setuptools["package-dir"] == {"imogic_jax.conf": "conf"}


def _yaml(path: str) -> dict:
    return OmegaConf.to_container(OmegaConf.load(REPO / "conf" / path))  # as Hydra reads it


def test_configuration_files_agree_with_the_dataclass_defaults():
    from imogic_jax.baselines.vices_config import VicesConfig
    from imogic_jax.tasks.block import BlockReward
    from imogic_jax.tasks.peg import PegReward
    from imogic_jax.training.config import AlgoConfig, TrainConfig

    top = {key: value for key, value in _yaml("config.yaml").items() if key not in ("defaults", "hydra")}
    fields = {field.name: field for field in dataclasses.fields(TrainConfig)}
    assert set(top) <= set(fields), set(top) - set(fields)
    # K and beta have no default in TrainConfig: each task's file sets the paper's values.
    required = {key for key in top if fields[key].default is dataclasses.MISSING}
    assert required == {"K", "beta"}
    def default(key):
        value = fields[key].default
        return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value

    assert {key: default(key) for key in top if key not in required} == {
        key: value for key, value in top.items() if key not in required}
    assert _yaml("algo/imogic.yaml") == dataclasses.asdict(AlgoConfig())
    vices = _yaml("algo/vices.yaml")
    assert {key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(VicesConfig()).items()} == vices
    assert _yaml("reward/block.yaml") == dataclasses.asdict(BlockReward())
    assert _yaml("reward/peg.yaml") == dataclasses.asdict(PegReward())


def test_the_executor_s_configuration_files_agree_with_its_dataclasses():
    from imogic_jax.executor.config import ExecutorConfig, RobotConfig
    from imogic_jax.executor.safety import Limits
    from imogic_jax.executor.sim_robot import SimConfig

    assert _yaml("limits/default.yaml") == dataclasses.asdict(Limits())
    top = {key: value for key, value in _yaml("executor.yaml").items() if key not in ("defaults", "hydra")}
    fields = {field.name: field for field in dataclasses.fields(ExecutorConfig)}
    assert top.pop("checkpoint") == "???" and fields["checkpoint"].default is dataclasses.MISSING
    assert top == {key: fields[key].default for key in top}
    assert set(fields) - set(top) == {"checkpoint", "robot", "limits"}
    sim = _yaml("robot/sim.yaml")
    own = {"task", "executor", "port", "report_dir"}
    assert sim.pop("sim") == {key: value for key, value in dataclasses.asdict(SimConfig()).items() if key not in own}
    robot_defaults = dataclasses.asdict(RobotConfig())
    robot_defaults.pop("sim")
    assert sim == robot_defaults
    udp = _yaml("robot/udp.yaml")
    assert udp["kind"] == "udp" and set(udp) == set(robot_defaults)
