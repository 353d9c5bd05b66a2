"""Deploy a checkpoint on a robot: `imogic-execute checkpoint=PATH [robot=sim|udp]`.

`python -m imogic_jax.executor` runs the same.

    python -m imogic_jax.executor checkpoint=outputs/block_task1/RUN                     # the simulated robot
    python -m imogic_jax.executor checkpoint=RUN duration_s=60 policy=best_elite
    python -m imogic_jax.executor checkpoint=RUN robot.sim.drop=0.2 robot.sim.push_at_s=1 robot.sim.push_force=40
    python -m imogic_jax.executor checkpoint=RUN robot=udp robot.task=peg_in_hole robot.address=192.168.1.20:47002

Outputs go to Hydra's run directory: executor_log.parquet, executor_report.json, executor.png.
Exit status 0 after a run that ended by its duration or success; 1 after a safety stop, an
interrupt, or an error while running (the report names it), or when the simulated robot did not
start; 2 when arming was refused (a bad configuration or checkpoint, or a robot state or first
command that breaks a limit: no torque was sent, only STOP).
"""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from omegaconf.errors import MissingMandatoryValue

from imogic_jax.cli.hydra_config import CONFIG_DIR, compose, fail, plain

PROGRAM = "imogic_jax executor"
# What a `???` left in the configuration means to the user.
REQUIRED = {"checkpoint": "checkpoint=PATH is required: a run directory of the training CLI, or its checkpoints/"}


def compose_config(*overrides: str):
    """The `ExecutorConfig` that `imogic-execute OVERRIDES...` runs (for notebooks and tests)."""
    from imogic_jax.executor.config import ExecutorConfig

    return ExecutorConfig.from_dict(compose("executor", overrides))


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="executor")
def main(cfg: DictConfig) -> None:
    """Validates the configuration, arms, runs, and exits with the status of the module docstring."""
    from imogic_jax.deployment import CheckpointError
    from imogic_jax.executor.arming import ArmingError
    from imogic_jax.executor.config import ExecutorConfig
    from imogic_jax.executor.session import deploy

    try:
        config = ExecutorConfig.from_dict(plain(cfg))
    except MissingMandatoryValue as error:
        fail(PROGRAM, ValueError(REQUIRED.get(str(error.full_key), f"{error.full_key} is required")))
    except (ValueError, TypeError) as error:
        fail(PROGRAM, error)
    try:
        report = deploy(config, Path(HydraConfig.get().runtime.output_dir),
                        log=lambda line: print(line, flush=True))
    except (CheckpointError, ArmingError, ValueError) as error:
        fail(PROGRAM, error)
    except KeyboardInterrupt:
        fail(PROGRAM, "interrupted outside the control loop (while arming, or while the record was written "
                      "after it); the robot got STOP if it was armed", status=1)
    except OSError as error:  # the link: robot.bind taken, an unreachable address
        fail(PROGRAM, f"the robot link failed: {error} (robot.bind = {config.robot.bind!r})")
    except RuntimeError as error:  # the loop failed (ExecutorError, report written) or the robot did not start
        fail(PROGRAM, error, status=1)
    if report["safety_stop"]:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
