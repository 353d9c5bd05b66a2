"""Train i-MOGIC policies with the stability-guaranteed search: `imogic-train`.

`python -m experiments.train` from a checkout runs the same.

    imogic-train                                  # block Task 1, the paper's settings
    imogic-train task=peg_in_hole num_seeds=5     # five searches in one program
    imogic-train --multirun K=1,2,4,8 beta=1,10 seed=0,1,2
    imogic-train hydra.run.dir=outputs/run1 resume=true

Outputs go to Hydra's run directory: metrics.jsonl, summary.json, checkpoints/, figures/.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

import imogic_jax


def config_dir() -> str:
    """The Hydra configuration: `imogic_jax/conf` in an installed wheel, `conf/` in a checkout."""
    package = Path(imogic_jax.__file__).resolve().parent
    for candidate in (package / "conf", package.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return str(candidate)
    raise FileNotFoundError(f"no Hydra configuration (config.yaml) in {package / 'conf'} or {package.parent / 'conf'}")


CONFIG_DIR = config_dir()


def compose_config(*overrides: str):
    """The `TrainConfig` that `imogic-train OVERRIDES...` runs (for notebooks and tests)."""
    from hydra import compose, initialize_config_dir

    from imogic_jax.training.config import TrainConfig

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        composed = compose("config", overrides=list(overrides))
    return TrainConfig.from_dict(_plain(composed))


def _plain(cfg: DictConfig) -> dict:
    """The composed configuration as plain, resolved dicts (the library never sees a DictConfig)."""
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)  # the root of a Hydra config is a mapping
    return {str(key): value for key, value in container.items()}


def run_directory(config, hydra_output: Path) -> Path:
    """`resume=<path>` continues that run in place; otherwise Hydra's output directory."""
    if isinstance(config.resume, str):
        path = Path(config.resume)
        if not path.is_dir():
            raise ValueError(f"config key 'resume' = {config.resume!r}: no such run directory")
        return path
    return hydra_output


def _fail(error: Exception) -> None:
    print(f"imogic_jax: error: {error}", file=sys.stderr, flush=True)
    raise SystemExit(2)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    """Validates the composed configuration, then trains (see the module docstring)."""
    from imogic_jax.deployment import CheckpointError
    from imogic_jax.training.config import TrainConfig

    try:
        config = TrainConfig.from_dict(_plain(cfg))
        run_dir = run_directory(config, Path(HydraConfig.get().runtime.output_dir))
    except (ValueError, TypeError) as error:
        _fail(error)
    from imogic_jax.runtime import configure_runtime

    configure_runtime()
    from imogic_jax.training.trainer import train

    print(f"imogic_jax: {config.task}, K={config.K}, beta={config.beta}, seeds {list(config.seeds)}, "
          f"backend {config.backend}; writing to {run_dir}", flush=True)
    try:
        summary = train(config, run_dir, log=lambda line: print(line, flush=True))
    except (CheckpointError, ValueError) as error:  # also bad task options met when building the task
        _fail(error)
    if summary is not None:
        final = summary["final_success_rate"]
        stability = summary["stability"]
        certificate = stability.get("certificate_violations")
        print(f"done: final success rate {', '.join(f'seed {k}: {v:.2f}' for k, v in final.items())}; "
              f"of {stability['sampled_parameter_sets']} sampled parameter sets {stability['violations']} violate "
              f"eq. (6) and {'(not checked)' if certificate is None else certificate} fail the hold certificate; "
              f"{stability['energy_rises']} rollouts gained energy, {stability['diverged']} diverged; "
              f"figures in {run_dir / 'figures'}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
