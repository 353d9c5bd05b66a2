"""Is the learned policy stable as it runs at 100 Hz? `python -m experiments.hold_stability RUNS...`

For every run under the given directories, restores the newest checkpoint, takes each seed's
deterministic policy (the distribution mean, as deployed) and prints the spectral radius of its
base spring-damper under the zero-order hold of the control period, with the task-space inertia
at the start (`imogic_jax.sampled_data`). A radius above 1 means the policy, stable in
continuous time by eq. (6), diverges in free motion near the goal when held at that rate.
"""

import argparse
import os
from pathlib import Path

from experiments.train import configure_runtime


def seed_radii(run_dir: Path, *, hold: float | None = None):
    """The run's TrainConfig and, per seed, the radius with the task's control period (or with
    `hold` seconds if given)."""
    import jax
    import numpy as np

    from imogic_jax import search
    from imogic_jax.sampled_data import hold_spectral_radius
    from imogic_jax.training.checkpoint import find_latest_meta
    from imogic_jax.training.config import TrainConfig
    from imogic_jax.training.trainer import Trainer, start_observation

    config = TrainConfig.from_stored(find_latest_meta(run_dir)["config"])
    trainer = Trainer(config, run_dir)
    state = trainer.checkpointer.restore(trainer.checkpointer.latest_iteration(), trainer.fresh_state())
    trainer.checkpointer.close()
    inertia = np.asarray(start_observation(trainer.task).inertia)
    radii = []
    for index in range(config.num_seeds):
        mean = search.mean_params(jax.tree.map(lambda leaf, i=index: leaf[i], state.search))
        radii.append(hold_spectral_radius(mean.base_stiffness, mean.base_damping, inertia,
                                          hold or trainer.task.timing.control_dt))
    return config, radii


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="run or multirun directories")
    parser.add_argument("--fast-hold", type=float, default=0.002,
                        help="a shorter hold (s) to compare with, e.g. the physics step (default 0.002)")
    args = parser.parse_args(argv)
    configure_runtime()  # before imogic_jax's modules import MJX
    from imogic_jax.training.checkpoint import CHECKPOINT_DIR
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
        config, radii = seed_radii(run_dir)
        _, fast = seed_radii(run_dir, hold=args.fast_hold)
        unstable = sum(radius > 1.0 for radius in radii)
        print(f"| `{os.path.relpath(run_dir)}` | {config.task} | {config.K} | {config.beta:g} | "
              f"{unstable}/{len(radii)} | {', '.join(f'{radius:.4f}' for radius in radii)} | "
              f"{', '.join(f'{radius:.4f}' for radius in fast)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
