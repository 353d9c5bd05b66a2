"""`imogic-hold-stability RUNS...`: is each learned policy stable as it runs, sampled and held?

For every finished run under the given directories, restores the newest checkpoint and, for
each seed's distribution mean (the policy a run deploys), prints
- its hold certificate at the control period T (`imogic_jax.hold`, float64): the ratios
  kappa (C1), local ratio (C2l) and local kappa (C3l), each to stay below 1;
- the spectral radii of the held loop linearised at the goal, on both sides of the mixture's
  switching surfaces (the larger of the two), at T and at 2 T, with the exact hold and with
  the simulator's substeps; below 1 is stable;
- free motion: rollouts of 10 s without contacts from 20 random starts, with the policy's
  wrench applied as it is (`passivity=off`) and behind the passivity layer, counting those that
  converge (V never above V_0 by more than 0.1% and below 5% of V_0 at the end) and those that
  diverge.

    imogic-hold-stability runs/ --json results/hold_stability.json
"""

import argparse
import json
import os
from pathlib import Path
from typing import Any

FREE_MOTION_STARTS = 20
FREE_MOTION_SECONDS = 10.0
RISE_TOLERANCE = 1e-3  # V above V_0 by more than this fraction: not converged
CONVERGED_FRACTION = 0.05  # V_T / V_0 at most this: converged


def _seed_means(run_dir: Path, config, task) -> list:
    import jax
    import numpy as np

    from imogic_jax import search
    from imogic_jax.training.checkpoint import Checkpointer
    from imogic_jax.training.trainer import initial_state, run_hold_spec

    checkpointer = Checkpointer(run_dir, keep=config.checkpoints_to_keep)
    try:
        latest = checkpointer.latest_iteration()
        if latest is None:
            raise FileNotFoundError(f"no checkpoint under {checkpointer.directory}")
        template = jax.tree.map(lambda leaf: np.stack([leaf] * config.num_seeds),
                                initial_state(config, task, run_hold_spec(config, task)))
        state = checkpointer.restore(latest, template)
    finally:
        checkpointer.close()
    return [search.mean_params(jax.tree.map(lambda leaf, i=index: leaf[i], state)) for index in range(config.num_seeds)]


def free_motion(task_name: str, task_options: dict, policies: list, *, seed: int = 0) -> dict[str, dict[str, Any]]:
    """Each policy from random starts without contacts, without and with the passivity layer.

    `FREE_MOTION_STARTS` starts, `FREE_MOTION_SECONDS` each; per mode, per policy: converged,
    diverged, max V/V_0 - 1, median V_T/V_0.
    """
    import jax
    import numpy as np

    from imogic_jax.rollout import Layer, rollout
    from imogic_jax.tasks import make_task

    task = make_task(task_name, **{**task_options, "contacts": False})
    probe = make_task(task_name, **{**task_options, **task.free_motion_options})
    starts = probe.sample_initial_qpos(np.random.default_rng(seed), FREE_MOTION_STARTS)
    horizon = round(FREE_MOTION_SECONDS / task.timing.control_dt)
    population = jax.tree.map(lambda *leaves: np.stack([np.asarray(leaf) for leaf in leaves]), *policies)
    results = {}
    for mode, layer in (("off", Layer(gate=False)), ("tank", Layer())):
        outcome = jax.device_get(rollout(task, population, starts, horizon=horizon, layer=layer))
        energy = outcome.lyapunov.reshape(len(policies), len(starts), -1)
        initial = energy[..., :1]
        rise = np.nanmax(energy / initial, axis=-1) - 1.0
        final = energy[..., -1] / initial[..., 0]
        diverged = outcome.diverged.reshape(len(policies), len(starts))
        converged = ~diverged & (rise <= RISE_TOLERANCE) & (final <= CONVERGED_FRACTION)
        results[mode] = {
            "converged": converged.sum(axis=1).tolist(),
            "diverged": diverged.sum(axis=1).tolist(),
            "energy_rise_max": [float(np.max(np.where(d, np.inf, r))) for d, r in zip(diverged, rise, strict=True)],
            "final_energy_median": [float(np.nanmedian(np.where(d, np.nan, f))) for d, f in zip(diverged, final,
                                                                                                  strict=True)],
        }
    return results


def run_report(run_dir: Path) -> dict[str, Any]:
    """Every seed's certificate, held radii and free motion, for one run."""
    from imogic_jax.deployment import certify, find_latest_meta
    from imogic_jax.tasks import make_task
    from imogic_jax.training.config import TrainConfig

    meta = find_latest_meta(run_dir)
    config = TrainConfig.from_stored(meta["config"])
    task = make_task(config.task, **config.task_options)
    means = _seed_means(run_dir, config, task)
    certificates = [certify(mean, meta["hold"]) for mean in means]
    motion = free_motion(config.task, dict(config.task_options), means, seed=config.seed)
    return {"run": os.path.relpath(run_dir), "task": config.task, "K": config.K, "beta": config.beta,
            "stability": config.stability, "passivity": config.passivity, "seeds": list(config.seeds),
            "certificates": certificates, "free_motion": motion}


def _radius(certificate: dict, key: str) -> float:
    return max(certificate["radii"][key].values())


def markdown_rows(report: dict[str, Any]) -> list[str]:
    """One table row per seed."""
    rows = []
    for index, (seed, certificate) in enumerate(zip(report["seeds"], report["certificates"], strict=True)):
        off, tank = (report["free_motion"][mode] for mode in ("off", "tank"))
        rows.append(
            f"| `{report['run']}` | {report['task']} | {report['stability']} / {report['passivity']} | {seed} | "
            f"{'yes' if certificate['certified'] else 'no'} | {certificate['kappa']:.3f} | "
            f"{certificate['local_ratio']:.3f} | {certificate['local_kappa']:.3f} | "
            f"{_radius(certificate, 'T_zoh'):.4f} / {_radius(certificate, 'T_substeps'):.4f} | "
            f"{_radius(certificate, '2T_zoh'):.4f} / {_radius(certificate, '2T_substeps'):.4f} | "
            f"{off['converged'][index]} ({off['diverged'][index]} diverged) | "
            f"{tank['converged'][index]} ({tank['diverged'][index]} diverged) |")
    return rows


HEADER = ("| run | task | stability / passivity | seed | certified | kappa (C1) | local ratio (C2l) | "
          "local kappa (C3l) | radius at T: zoh / substeps | radius at 2T: zoh / substeps | "
          f"free motion, {FREE_MOTION_STARTS} starts, converged: passivity off | with the layer |")


def main(argv=None) -> int:
    """Prints one Markdown table row per seed of every run; returns 2 when no finished run is found."""
    parser = argparse.ArgumentParser(prog="imogic-hold-stability", description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="run or multirun directories")
    parser.add_argument("--json", type=Path, help="also write every number to this file")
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
    print(HEADER)
    print("|" + "|".join("---" for _ in range(HEADER.count("|") - 1)) + "|")
    reports = []
    for run_dir in run_dirs:
        report = run_report(run_dir)
        reports.append(report)
        for row in markdown_rows(report):
            print(row, flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(reports, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
