"""The paper's two initialisations of the search for a task (section V).

Uninformative for the block tasks, informative for the peg, from the task's start and its
task-space inertia.
"""

from collections.abc import Sequence

import jax
import numpy as np

from imogic_jax import search
from imogic_jax.hold import HoldSpec, certificate, make_hold_spec
from imogic_jax.impedance_design import reaching_stiffness, structured_critical_damping
from imogic_jax.tasks.base import Task
from imogic_jax.validation import require

INITS = ("informative", "uninformative")
# The certificate's upper damping bound (C3l) is checked at this multiple of the control period.
HOLD_MARGIN = 2.0


def hold_spec(task: Task, *, margin: float = HOLD_MARGIN) -> HoldSpec:
    """The hold certificate's spec for `task`.

    (C1) and (C2l) at its control period T, (C1) over its inertia samples; (C3l) at `margin` T
    with its goal inertia and physics step (`imogic_jax.hold`). ValueError for a task without
    inertia samples or goal inertia.

    Args:
        task: the task.
        margin: T_u / T, >= 1.

    Returns:
        The spec.
    """
    require(margin >= 1.0, "hold margin", margin, "a number >= 1 (the upper damping bound at margin x T)")
    period = task.timing.control_dt
    return make_hold_spec(period, np.linalg.inv(task.inertia_samples()), task.goal_inertia(),
                          upper_period=margin * period, physics_step=period / task.timing.num_substeps)


def initial_search_state(
    task: Task,
    config: search.SearchConfig,
    *,
    init: str = "uninformative",
    stiffness: float | None = 10.0,
    rotation_stiffness: float = 4.0,
    damping: float | None = None,
    attractors: Sequence[Sequence[float]] | None = None,
    informative_dof: float = search.DEFAULT_INFORMATIVE_DOF,
    sharpness_dof: float = search.DEFAULT_SHARPNESS_DOF,
    sharpness: float = search.DEFAULT_SHARPNESS,
    attractor_variance: float = search.DEFAULT_ATTRACTOR_VARIANCE,
    hold: HoldSpec | None = None,
) -> search.SearchState:
    """The initial sampling distribution of a search on `task`.

    The mean base stiffness is `stiffness` on the translational axes (the first min(D, 3)) and
    `rotation_stiffness` on the others; `stiffness=None` (informative only) takes the paper's
    scheme, `reaching_stiffness` for the task's episode at the start's task-space inertia.

    Args:
        task: the task; its `start_observation()` gives the start s0 and the inertia.
        config: the search structure (D must be `task.dim`).
        init: "uninformative" (`search.init_uninformative`, the block tasks) or "informative"
            (`search.init_informative`, the peg).
        stiffness: N/m, or None as above.
        rotation_stiffness: N m/rad, 6-D tasks only.
        damping: uninformative only: the mean damping (N s/m) x I; None damps critically for
            the start's inertia (per block when the search is block-diagonal).
        attractors: K points of D coordinates (goal frame): the attractors' initial mean; None
            keeps the goal.
        informative_dof: informative only, the matrices' initial dof.
        sharpness_dof: informative only, the initial dof of every l_k.
        sharpness: the mean of every l_k.
        attractor_variance: uninformative only, the attractors' variance x I.
        hold: with `config.stability == "hold"`, the spec the initial mean must pass (default
            `hold_spec(task)`); a mean that fails raises ValueError naming the margins.

    Returns:
        The initial `SearchState`.
    """
    require(init in INITS, "init", init, f"one of {INITS}")
    require(config.dim == task.dim, "SearchConfig.dim", config.dim, f"the task's D = {task.dim}")
    require(stiffness is not None or init == "informative", "stiffness", stiffness,
            "a number > 0, or None with init='informative' (the paper's scheme)")
    observation = task.start_observation()
    dim = task.dim
    translation = min(dim, 3)
    inertia = np.asarray(observation.inertia)
    translational = (
        np.diag(reaching_stiffness(inertia, task.timing.duration))[:translation]
        if stiffness is None
        else stiffness
    )
    base_stiffness = np.full(dim, rotation_stiffness)
    base_stiffness[:translation] = translational
    base_stiffness = np.diag(base_stiffness)
    if init == "informative":
        state = search.init_informative(
            config,
            inertia=inertia,
            base_stiffness=base_stiffness,
            initial_position=np.asarray(observation.s),
            dof=informative_dof,
            sharpness_dof=sharpness_dof,
            sharpness=sharpness,
        )
    else:
        mean_damping = (
            structured_critical_damping(inertia, base_stiffness, num_blocks=config.num_blocks)
            if damping is None
            else damping * np.eye(dim)
        )
        state = search.init_uninformative(
            config,
            stiffness=base_stiffness,
            damping=mean_damping,
            attractor_variance=attractor_variance,
            sharpness=sharpness,
        )
    if attractors is not None and config.num_components > 0:
        points = np.asarray(attractors, np.float32)
        require(points.shape == (config.num_components, dim), "attractors (shape)", points.shape,
                f"K = {config.num_components} points of D = {dim} coordinates (goal frame)")
        state = state._replace(attractor_mean=jax.device_put(points.reshape(-1)))
        state = state._replace(best_params=jax.device_put(search.mean_params(jax.device_get(state))))
    if config.stability == "hold":
        spec = hold_spec(task) if hold is None else hold
        # On the host (NumPy): eager JAX would load or compile an executable per operation (0.6 s).
        mean = certificate(*jax.device_get((search.mean_params(jax.device_get(state)), spec)))
        require(bool(mean.certified), "the initial distribution's mean",
                f"kappa = {float(mean.kappa):.3g}, local ratio = {float(mean.local_ratio):.3g}, local kappa = "
                f"{float(mean.local_kappa):.3g} at a control period of {float(spec.period) * 1e3:g} ms",
                "each below 1 (the hold certificate, docs/stability.md): a lower initial stiffness or damping, "
                "or stability=continuous")
    return state
