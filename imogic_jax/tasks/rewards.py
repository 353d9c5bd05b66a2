"""The reward shared by the tasks: a log-shaped distance cost plus quadratic penalties.

    shape(d) = w d^2 + v log(1 + d^2 / a)                                         (1)

is the authors' peg reward (after Levine, Finn, Darrell, Abbeel, JMLR 2016), written
`w d^2 + v log(d^2 + a) - v log a` in their files. The log part is steepest at d = sqrt(a)
(3 mm for a = 1e-5 m^2), so the last millimetres of an insertion still pay, unlike with d^2
alone. `log1p` keeps float32 accurate near the goal, where the difference of two logs loses
digits (relative error 7e-8 against 5e-5 at d = 0.1 mm).
"""

import dataclasses

import jax.numpy as jnp

from imogic_jax.arrays import Array
from imogic_jax.validation import is_number, require


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of a task's per-step reward, a negative cost.

        r = -c shape(d) - force_weight |u|^2,    c = final_weight at the last step, else 1,

    with `shape` of eq. (1), `d` a distance from the goal (m, or rad for an orientation error)
    and `u` the wrench. Subclasses add task-specific terms; every weight is finite and >= 0 and
    `log_offset` > 0, checked at construction.
    """

    distance_weight: float = 1.0  # w, on d^2 (m^-2)
    log_weight: float = 2.0  # v
    log_offset: float = 1e-5  # a (m^2): the log term is steepest at d = sqrt(a) = 3 mm
    force_weight: float = 1e-6  # on |u|^2
    final_weight: float = 20.0  # how many times shape(d) counts at the last control step

    def __post_init__(self):
        """Checks every weight."""
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            require(is_number(value) and value >= 0.0, f"{type(self).__name__}.{field.name}", value,
                    "a finite number >= 0")
        require(self.log_offset > 0.0, f"{type(self).__name__}.log_offset", self.log_offset,
                "a finite number > 0 (it is inside a log)")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The weights' names, as config files spell them."""
        return tuple(field.name for field in dataclasses.fields(cls))


def log_shaped_cost(squared_distance: Array, weights: RewardWeights) -> Array:
    """shape(d) of eq. (1), from d^2; 0 at the goal."""
    return weights.distance_weight * squared_distance + weights.log_weight * jnp.log1p(
        squared_distance / weights.log_offset
    )


def final_factor(weights: RewardWeights, is_final: Array) -> Array:
    """C of `RewardWeights`: `final_weight` at the last control step, else 1."""
    return jnp.where(is_final, weights.final_weight, 1.0)


def force_cost(wrench: Array, weights: RewardWeights) -> Array:
    """force_weight |u|^2."""
    return weights.force_weight * jnp.sum(wrench**2)

