"""`imogic-hold-stability RUNS...`: is each learned policy stable as it runs at 100 Hz?

For every run under the given directories, restores the newest checkpoint, takes each seed's
distribution mean and prints the spectral radius of its base spring-damper under the
zero-order hold of the control period, with the task-space inertia at the start
(`imogic_jax.sampled_data`). A radius above 1 means the policy, stable in continuous time by
eq. (6), diverges in free motion near the goal when held at that rate.
"""

import argparse
import os
from pathlib import Path


def seed_radii(run_dir: Path, holds: tuple[float | None, ...]) -> tuple:
    """The run's TrainConfig and the radius of each seed's mean, per hold period.

    A hold period of None is the task's control period.
    """
    import jax
    import numpy as np

    from imogic_jax import search
    from imogic_jax.deployment import find_latest_meta
    from imogic_jax.sampled_data import hold_spectral_radius
    from imogic_jax.tasks import make_task
    from imogic_jax.training.checkpoint import Checkpointer
    from imogic_jax.training.config import TrainConfig
    from imogic_jax.training.trainer import initial_state

    config = TrainConfig.from_stored(find_latest_meta(run_dir)["config"])
    task = make_task(config.task, **config.task_options)
    checkpointer = Checkpointer(run_dir, keep=config.checkpoints_to_keep)
    template = jax.tree.map(lambda leaf: np.stack([leaf] * config.num_seeds), initial_state(config, task))
    latest = checkpointer.latest_iteration()
    if latest is None:
        raise FileNotFoundError(f"no checkpoint under {checkpointer.directory}")
    state = checkpointer.restore(latest, template)
    checkpointer.close()
    inertia = np.asarray(task.start_observation().inertia)
    means = [search.mean_params(jax.tree.map(lambda leaf, i=index: leaf[i], state))
             for index in range(config.num_seeds)]
    radii = [[hold_spectral_radius(mean.base_stiffness, mean.base_damping, inertia, hold or task.timing.control_dt)
              for mean in means] for hold in holds]
    return config, radii


def main(argv=None) -> int:
    """Prints one Markdown table row per run; returns 2 when no finished run is found."""
    parser = argparse.ArgumentParser(prog="imogic-hold-stability", description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="run or multirun directories")
    parser.add_argument("--fast-hold", type=float, default=0.002,
                        help="a shorter hold (s) to compare with, e.g. the physics step (default 0.002)")
    args = parser.parse_args(argv)
    from imogic_jax.runtime import configure_runtime

    configure_runtime()
    from imogic_jax.deployment import CHECKPOINT_DIR
    from imogic_jax.training.records import SUMMARY_FILE

    run_dirs = sorted({summary.parent for path in args.paths for summary in path.rglob(SUMMARY_FILE)
                       if (summary.parent / CHECKPOINT_DIR).is_dir()})
    if not run_dirs:
        print(f"hold_stability: no finished run with checkpoints under {', '.join(map(str, args.paths))}")
        return 2
    print("| run | task | K | β | seeds with radius > 1 | radius per seed | "
          f"radius per seed, {args.fast_hold * 1e3:g} ms hold |")
    print("|---|---|---|---|---|---|---|")
    for run_dir in run_dirs:
        config, (radii, fast) = seed_radii(run_dir, (None, args.fast_hold))
        unstable = sum(radius > 1.0 for radius in radii)
        print(f"| `{os.path.relpath(run_dir)}` | {config.task} | {config.K} | {config.beta:g} | "
              f"{unstable}/{len(radii)} | {', '.join(f'{radius:.4f}' for radius in radii)} | "
              f"{', '.join(f'{radius:.4f}' for radius in fast)} |")
    return 0
