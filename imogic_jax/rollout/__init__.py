"""Batched rollouts of i-MOGIC policies on a task, with MJX or MuJoCo's C engine.

    fn = make_rollout(task, backend="auto", num_rollouts=B)   # build (and compile) once
    rollouts = fn(params, initial_qpos)                       # (B, ...) leaves -> Rollouts

`rollout(task, params, initial_qpos)` runs a population (P) from several starts (E) as one
flat batch of P * E, population-major. Both engines share the per-step computation
(`step.control_step`) and the summary (`summary.summarize_records`). Importing this package
does not import MJX; building an MJX rollout does.
"""

from imogic_jax.rollout.backends import BACKENDS, resolve_backend
from imogic_jax.rollout.devices import SHARDING
from imogic_jax.rollout.engines import RolloutFn, make_rollout, rollout
from imogic_jax.rollout.step import PASSIVITY_MODES, Layer, StepRecord, control_step
from imogic_jax.rollout.summary import Rollouts, StabilityReport, stability_report, summarize_records

__all__ = [
    "BACKENDS",
    "PASSIVITY_MODES",
    "SHARDING",
    "Layer",
    "RolloutFn",
    "Rollouts",
    "StabilityReport",
    "StepRecord",
    "control_step",
    "make_rollout",
    "resolve_backend",
    "rollout",
    "stability_report",
    "summarize_records",
]
