"""Train i-MOGIC policies with the stability-guaranteed search: `imogic-train`.

`python -m experiments.train` from a checkout runs the same.

    imogic-train                                  # block Task 1, the paper's settings
    imogic-train task=peg_in_hole num_seeds=5     # five searches in one program
    imogic-train --multirun K=1,2,4,8 beta=1,10 seed=0,1,2
    imogic-train hydra.run.dir=outputs/run1 resume=true

Outputs go to Hydra's run directory: metrics.jsonl, summary.json, checkpoints/, figures/.
Exit status 0 after a finished or interrupted run (a checkpoint saved), 1 after a stop on the
robot (backend=robot: its finished rollouts are journaled, resume=true continues), 2 when the
configuration or a checkpoint was refused.
"""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from imogic_jax.cli.hydra_config import CONFIG_DIR, compose, fail, plain

PROGRAM = "imogic_jax"


def compose_config(*overrides: str):
    """The `TrainConfig` that `imogic-train OVERRIDES...` runs (for notebooks and tests)."""
    from imogic_jax.training.config import TrainConfig

    return TrainConfig.from_dict(compose("config", overrides))


def run_directory(config, hydra_output: Path) -> Path:
    """`resume=<path>` continues that run in place; otherwise Hydra's output directory."""
    if isinstance(config.resume, str):
        path = Path(config.resume)
        if not path.is_dir():
            raise ValueError(f"config key 'resume' = {config.resume!r}: no such run directory")
        return path
    return hydra_output


_LISTED_SEEDS = 8  # more seeds than this are printed as a range and a summary


def seeds_text(seeds) -> str:
    """`seeds [0, 1, 2]`, or `seeds 0-1023 (1024)` for a sweep."""
    seeds = list(seeds)
    return f"seeds {seeds}" if len(seeds) <= _LISTED_SEEDS else f"seeds {seeds[0]}-{seeds[-1]} ({len(seeds)})"


def success_text(final: dict) -> str:
    """Each seed's final success rate, or their spread over a sweep (summary.json has each)."""
    if len(final) <= _LISTED_SEEDS:
        return ", ".join(f"seed {seed}: {rate:.2f}" for seed, rate in final.items())
    rates = sorted(final.values())
    return (f"mean {sum(rates) / len(rates):.2f}, median {rates[len(rates) // 2]:.2f}, min {rates[0]:.2f}, "
            f"max {rates[-1]:.2f} over {len(rates)} seeds (each in summary.json)")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    """Validates the composed configuration, then trains (see the module docstring)."""
    from imogic_jax.deployment import CheckpointError
    from imogic_jax.training.config import TrainConfig

    try:
        config = TrainConfig.from_dict(plain(cfg))
        run_dir = run_directory(config, Path(HydraConfig.get().runtime.output_dir))
    except (ValueError, TypeError) as error:
        fail(PROGRAM, error)
    from imogic_jax.runtime import configure_runtime, freeze_before_exit
    from imogic_jax.training import distributed

    if config.distributed.active:
        try:
            distributed.join(config.distributed)
        except ValueError as error:
            fail(PROGRAM, error)
    configure_runtime()
    train: Callable[..., dict[str, Any] | None]
    if config.algo.name == "vices":
        from imogic_jax.baselines.ppo import train_vices as train

        print(f"imogic_jax: {config.task}, VICES with Brax PPO, {seeds_text(config.seeds)}; writing to {run_dir}",
              flush=True)
    else:
        from imogic_jax.training.trainer import train

        print(f"imogic_jax: {config.task}, K={config.K}, beta={config.beta}, {seeds_text(config.seeds)}, "
              f"backend {config.backend}; writing to {run_dir}", flush=True)
    try:
        summary = train(config, run_dir, log=lambda line: print(line, flush=True))
    except (CheckpointError, ValueError) as error:  # also bad task options met when building the task
        fail(PROGRAM, error)
    except RuntimeError as error:
        if config.backend != "robot":
            raise
        # A safety stop or an interrupt on the robot (the finished rollouts are journaled), or a
        # robot state that forbids arming.
        fail(PROGRAM, error, status=1)
    if summary is not None and config.algo.name == "vices":
        final = summary["final_success_rate"]
        print(f"done: final success rate {success_text(final)}; "
              f"{summary['stability']['diverged']} of {summary['stability']['rollouts']} rollouts diverged "
              f"(VICES claims no stability); outputs in {run_dir}", flush=True)
    elif summary is not None:
        final = summary["final_success_rate"]
        stability = summary["stability"]
        certificate = stability.get("certificate_violations")
        print(f"done: final success rate {success_text(final)}; "
              f"of {stability['sampled_parameter_sets']} sampled parameter sets {stability['violations']} violate "
              f"eq. (6) and {'(not checked)' if certificate is None else certificate} fail the hold certificate; "
              f"{stability['energy_rises']} rollouts gained energy, {stability['diverged']} diverged; "
              + (f"figures in {run_dir / 'figures'}" if config.figures else f"outputs in {run_dir} (figures=false)"),
              flush=True)
    freeze_before_exit()


if __name__ == "__main__":
    main()
