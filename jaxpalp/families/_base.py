"""What every component family provides, and the pieces the three families share.

A family is a small record of pure functions (in the style of ``optax.GradientTransformation``):
all of them are jit-safe, use no Python control flow on their inputs, and broadcast over
``f``, ``loc`` and ``scale``. ``loc`` and ``scale`` (> 0) are the parameters of a normal
distribution in the family's *working variable* y (y = log F for the log-normal, y = F
for the others); F is a force peak prominence in N.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

#: log sqrt(2 pi), the normal density's constant.
LOG_SQRT_2PI = float(0.5 * np.log(2.0 * np.pi))
#: The supports a family can have (named as in ``numpyro.distributions.constraints``).
SUPPORTS = ("real", "positive", "nonnegative")


class Family(NamedTuple):
    """One component family of the sensor mixtures p_K(F | cell).

    Attributes:
        name: the family's name, as stored in tables and model files.
        support: where F lives: ``"real"``, ``"positive"`` (F > 0) or ``"nonnegative"``
            (F >= 0); one of :data:`SUPPORTS`.
        log_prob: ``(f, loc, scale, log_mass=None) -> log p(F)`` (1/N); ``-inf`` outside
            the support. ``log_mass``: the family's ``log_mass(loc, scale)`` when the
            caller computed it already (once per cell rather than once per row).
        log_mass: ``(loc, scale) -> log Z``, the log of the mass of the working variable's
            normal N(loc, scale) that the support keeps (0 unless truncated).
        log_cdf: ``(upper, loc, scale) -> log P(F <= upper)``, the log mass below an upper
            bound in N (what the zero bin of the fit scores).
        moments: ``(loc, scale) -> (mean, variance)`` of F, in N and N^2.
        sample: ``(key, loc, scale) -> F``: one draw per element of ``loc`` (N).
        quadrature_points: ``(loc, scale, z) -> points``: for components of shape
            ``(..., m)`` and standardised offsets z of shape (n_z,), sorted points on the F
            axis (N), shape ``(..., m * n_z [+ extra])``, on which the trapezoid rule
            resolves every component (the information-gain rule integrates on them).
        working: ``f -> y``, the working variable in which a component is normal.
        log_jacobian: ``f -> log |dy/dF|``, so that
            ``log_prob(f) = log p_y(working(f)) + log_jacobian(f)``.
        in_support: ``f -> bool``, True where F is in the support.
    """

    name: str
    support: str
    log_prob: Callable
    log_mass: Callable
    log_cdf: Callable
    moments: Callable
    sample: Callable
    quadrature_points: Callable
    working: Callable
    log_jacobian: Callable
    in_support: Callable


def normal_log_pdf(y, loc, scale):
    """log N(y; loc, scale), elementwise (broadcasting)."""
    z = (y - loc) / scale
    return -0.5 * z * z - jnp.log(scale) - LOG_SQRT_2PI


def standard_points(loc, scale, z):
    """The points loc + scale z of every component, flattened over components.

    Args:
        loc, scale: component parameters, shape ``(..., m)``.
        z: standardised offsets, shape (n_z,).

    Returns:
        Unsorted points, shape ``(..., m * n_z)``.
    """
    z = jnp.asarray(z, jnp.result_type(loc))
    pts = jnp.asarray(loc)[..., None] + jnp.asarray(scale)[..., None] * z
    return pts.reshape(pts.shape[:-2] + (-1,))


def no_mass_lost(loc, scale):
    """log Z = 0: the support keeps all of N(loc, scale)."""
    return 0.0


def zeros_like_f(f):
    """0 with the shape and float dtype of f (the log-Jacobian of the identity map)."""
    return jnp.zeros_like(jnp.asarray(f, jnp.result_type(f, float)))
