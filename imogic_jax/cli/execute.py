"""Deploy a checkpoint on a robot: `imogic-execute checkpoint=PATH [robot=sim|udp]`.

`python -m imogic_jax.executor` runs the same.

    python -m imogic_jax.executor checkpoint=outputs/block_task1/RUN                     # the simulated robot
    python -m imogic_jax.executor checkpoint=RUN duration_s=60 policy=best_elite
    python -m imogic_jax.executor checkpoint=RUN robot.sim.drop=0.2 robot.sim.push_at_s=1 robot.sim.push_force=40
    python -m imogic_jax.executor checkpoint=RUN robot=udp task=peg_in_hole robot.address=192.168.1.20:47002

Outputs go to Hydra's run directory: executor_log.parquet, executor_report.json, executor.png.
Exit status 0 after a run that ended by its duration or success, 1 after a safety stop or an
interrupt, 2 when arming was refused (a bad configuration or checkpoint: nothing was sent).
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue

from imogic_jax.cli.train import CONFIG_DIR


def _plain(cfg: DictConfig) -> dict:
    values = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    assert isinstance(values, dict)  # the root of a Hydra config is a mapping
    return {str(key): value for key, value in values.items()}


def compose_config(*overrides: str):
    """The `ExecutorConfig` that `python -m imogic_jax.executor OVERRIDES...` runs (notebooks, tests)."""
    from hydra import compose, initialize_config_dir

    from imogic_jax.executor.config import ExecutorConfig

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        composed = compose("executor", overrides=list(overrides))
    return ExecutorConfig.from_dict(_plain(composed))


def _fail(error: Exception) -> None:
    print(f"imogic_jax executor: error: {error}", file=sys.stderr, flush=True)
    raise SystemExit(2)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="executor")
def main(cfg: DictConfig) -> None:
    """Validates the configuration, arms, runs, and exits with the status of the module docstring."""
    from imogic_jax.deployment import CheckpointError
    from imogic_jax.executor.arming import ArmingError
    from imogic_jax.executor.config import ExecutorConfig
    from imogic_jax.executor.session import deploy

    try:
        config = ExecutorConfig.from_dict(_plain(cfg))
    except MissingMandatoryValue as error:
        what = {"checkpoint": "checkpoint=PATH is required: a run directory of the training CLI, or its checkpoints/",
                "robot.task": "robot.task=TASK is required with robot=udp: the task the robot is set up for"}
        _fail(ValueError(what.get(str(error.full_key), f"{error.full_key} is required")))
    except (ValueError, TypeError) as error:
        _fail(error)
    try:
        report = deploy(config, Path(HydraConfig.get().runtime.output_dir),
                        log=lambda line: print(line, flush=True))
    except (CheckpointError, ArmingError, ValueError) as error:
        _fail(error)
    if report["safety_stop"]:
        raise SystemExit(1)


if __name__ == "__main__":
    sys.exit(main())
