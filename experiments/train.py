"""Train i-MOGIC policies with the stability-guaranteed search: `python -m experiments.train`.

    python -m experiments.train                                  # block Task 1, the paper's settings
    python -m experiments.train task=peg_in_hole num_seeds=5     # five searches in one program
    python -m experiments.train --multirun K=1,2,4,8 beta=1,10 seed=0,1,2
    python -m experiments.train hydra.run.dir=outputs/run1 resume=true

Outputs go to Hydra's run directory: metrics.jsonl, summary.json, checkpoints/, figures/.
"""

import contextlib
import io
import logging
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def configure_runtime() -> None:
    """For the command-line tools: JAX's compilation cache outside the repo; quiet JAX, orbax and
    MuJoCo logs. Call before importing the rest of imogic_jax."""
    import jax
    import mujoco

    with contextlib.redirect_stdout(io.StringIO()):
        import mujoco.mjx  # noqa: F401  (its import prints a notice about the optional warp backend)

    jax.config.update(
        "jax_compilation_cache_dir",
        os.environ.get("IMOGIC_JAX_CACHE", os.path.expanduser("~/.cache/imogic_jax/jax")),
    )
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    for name in ("absl", "jax", "orbax", "jax._src"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # MuJoCo prints a warning for each diverging simulation and appends it to ./MUJOCO_LOG.TXT;
    # the engines flag those rollouts (metrics.jsonl: `diverged`), so keep them out of the console.
    mujoco_log = logging.getLogger("mujoco")
    mujoco.set_mju_user_warning(lambda message: mujoco_log.debug(message))


def compose_config(*overrides: str):
    """The `TrainConfig` that `python -m experiments.train OVERRIDES...` runs (for notebooks, tests)."""
    from hydra import compose, initialize_config_dir

    from imogic_jax.training.config import TrainConfig

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        composed = compose("config", overrides=list(overrides))
    return TrainConfig.from_dict(OmegaConf.to_container(composed, resolve=True))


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
    from imogic_jax.training.checkpoint import CheckpointError
    from imogic_jax.training.config import TrainConfig

    try:
        config = TrainConfig.from_dict(OmegaConf.to_container(cfg, resolve=True))
        run_dir = run_directory(config, Path(HydraConfig.get().runtime.output_dir))
    except (ValueError, TypeError) as error:
        _fail(error)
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
        print(f"done: final success rate {', '.join(f'seed {k}: {v:.2f}' for k, v in final.items())}; "
              f"{summary['stability']['violations']} stability violations in "
              f"{summary['stability']['sampled_parameter_sets']} sampled parameter sets; "
              f"figures in {run_dir / 'figures'}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
