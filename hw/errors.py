"""The rig side's error types and its one check of a numeric field.

:class:`RigError` is the base of everything a rig raises: :class:`RigTimeout` (the rig
stopped answering), :class:`RigProtocolError` (it answered something that is not the
protocol) and :class:`hw.safety.SafetyAbort` (a sweep refused or aborted for a safety
cause). Bad *input* (a command field, a limit) raises ``ValueError`` naming the field,
through :func:`finite_number`.
"""

from __future__ import annotations

import math

import numpy as np


class RigError(RuntimeError):
    """A rig failed (base class of the rig errors)."""


class RigTimeout(RigError):
    """The rig stopped answering (watchdog / reply timeout)."""


class RigProtocolError(RigError):
    """The rig answered something that is not the protocol (garbage, wrong schema)."""


def finite_number(name: str, value, *, positive: bool = False) -> float:
    """``value`` as a finite float (``> 0`` with ``positive``), else ValueError naming ``name``
    (neither a boolean nor a string is a number here)."""
    if isinstance(value, bool | np.bool_ | str | bytes):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(
            f"{name}: expected a finite number{' > 0' if positive else ''}, got {value!r}"
        )
    return v
