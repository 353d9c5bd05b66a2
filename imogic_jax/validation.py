"""Checks of values where they enter imogic_jax (configs, constructors, files).

A failure names the value, what it was, and what is allowed.
"""

import math
from collections.abc import Iterable
from typing import Any

import numpy as np


def require(condition: bool | np.bool_, name: str, value: Any, allowed: str) -> None:
    """Raises ValueError "NAME = VALUE is not allowed; allowed: ALLOWED" unless `condition`."""
    if not condition:
        raise ValueError(f"{name} = {value!r} is not allowed; allowed: {allowed}")


def is_int(value: Any) -> bool:
    """An integer (NumPy's too), not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A finite real number (bool excluded)."""
    if isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def reject_unknown(names: Iterable[str], known: Iterable[str], what: str) -> None:
    """Raises ValueError if `names` has any not in `known`, listing the known ones."""
    known = sorted(known)
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise ValueError(f"unknown {what}(s) {', '.join(unknown)}; the {what}s are {', '.join(known)}")
