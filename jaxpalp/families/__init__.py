"""The component families of the sensor mixtures, one definition each.

Every density of F (force peak prominence, N) in the project, the controller's
``MixtureTable`` and the fit's NumPyro distributions alike, is a finite mixture of one of
these families, and both call the functions here (``docs/models.md``):

- ``"normal"``: F ~ N(loc, scale).
- ``"lognormal"``: log F ~ N(loc, scale); support F > 0.
- ``"truncnormal"``: N(loc, scale) truncated to F >= 0.

Usage::

    from jaxpalp import families
    fam = families.get("truncnormal")
    lp = fam.log_prob(f, loc, scale)          # broadcasting, jit-safe
    mean, var = fam.moments(loc, scale)

Each family is a :class:`Family`, a record of pure JAX functions (see its attributes).
"""

from __future__ import annotations

from . import lognormal, normal, truncnormal
from ._base import LOG_SQRT_2PI, SUPPORTS, Family

_REGISTRY: dict[str, Family] = {
    m.FAMILY.name: m.FAMILY for m in (normal, lognormal, truncnormal)
}
#: Names of the families, in a fixed order.
FAMILIES: tuple[str, ...] = tuple(_REGISTRY)

__all__ = ["FAMILIES", "LOG_SQRT_2PI", "SUPPORTS", "Family", "check", "get"]


def get(name: str, field: str = "family") -> Family:
    """The family called ``name``.

    Args:
        name: one of :data:`FAMILIES`.
        field: the name of the field being checked, for the error message.

    Raises:
        ValueError: ``"<field>: expected one of (...), got '<name>'"`` for any other name.
    """
    family = _REGISTRY.get(name) if isinstance(name, str) else None
    if family is None:
        raise ValueError(f"{field}: expected one of {FAMILIES}, got {name!r}")
    return family


def check(name: str, field: str = "family") -> str:
    """``name`` itself if it names a family (for validating a field), else the
    ``ValueError`` of :func:`get`."""
    return get(name, field).name
