"""Shared set-up of SVI and NUTS fits: one direction's spec, design and observations."""

from __future__ import annotations

import dataclasses
import sys
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxpalp.grid import DIRECTIONS, PROBE_STIFFNESS_RANGE
from models.calibration import Calibration, condition_label
from models.mixture import Design, MixtureSpec, design, spec_for_data


class Problem(NamedTuple):
    """One direction's fitting problem.

    Attributes:
        direction: "lateral" or "longitudinal".
        spec: the mixture's spec, scaled to the rows.
        x: the rows' design (jnp arrays).
        f: the rows' prominences F (N), shape (n,).
        n_obs: rows per cell, DataArray (condition, stiffness).
    """

    direction: str
    spec: MixtureSpec
    x: Design
    f: jnp.ndarray
    n_obs: xr.DataArray


def cell_counts(calibration: Calibration, direction: str) -> xr.DataArray:
    """Rows per (condition, stiffness) cell of one direction."""
    sub = calibration.where_direction(direction)
    ks = sub.stiffnesses()
    conds = [*sub.depths(), np.nan]
    counts = np.zeros((len(conds), ks.size), np.int64)
    for j, d in enumerate(conds):
        in_c = np.isnan(sub.depth_mm) if np.isnan(d) else sub.depth_mm == d
        for i, k in enumerate(ks):
            counts[j, i] = int(np.sum(in_c & (sub.stiffness_nm_per_rad == k)))
    return xr.DataArray(
        counts, dims=("condition", "stiffness"),
        coords={"condition": [condition_label(d) for d in conds],
                "condition_depth_mm": ("condition", np.asarray(conds, float)),
                "stiffness": ks},
        attrs={"long_name": "calibration rows per cell"},
    )


def problems(
    calibration: Calibration,
    *,
    family: str | dict[str, str],
    n_components: int,
    depth_degree: int,
    stiffness_degree: int,
    directions: tuple[str, ...] | None = None,
    stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
) -> list[Problem]:
    """A :class:`Problem` per direction present in the calibration (or in ``directions``).

    ``family`` may be one name or a dict by direction.
    """
    if not isinstance(calibration, Calibration):
        raise TypeError(
            f"calibration: expected a models.Calibration (see fitting.data), got "
            f"{type(calibration)!r}"
        )
    wanted = directions or tuple(d for d in DIRECTIONS if np.any(calibration.direction == d))
    out = []
    for d in wanted:
        sub = calibration.where_direction(d)
        if len(sub) == 0:
            raise ValueError(f"direction: no calibration rows for {d!r}")
        fam = family[d] if isinstance(family, dict) else family
        spec = spec_for_data(
            sub.prominence_n, sub.depth_mm, family=fam, n_components=n_components,
            depth_degree=depth_degree, stiffness_degree=stiffness_degree,
            stiffness_range_nm_per_rad=stiffness_range,
        )
        x = Design(*(jnp.asarray(a) for a in design(sub.depth_mm, sub.stiffness_nm_per_rad, spec)))
        out.append(Problem(d, spec, x, jnp.asarray(sub.prominence_n), cell_counts(calibration, d)))
    return out


def structure_of(spec: MixtureSpec) -> MixtureSpec:
    """The spec less its data scaling (carried by the design as data), the key of compiled
    SVI / NUTS programs: both directions and every refit of one structure share them."""
    return dataclasses.replace(spec, center=0.0, spread=1.0, nn_center=0.0, nn_spread=1.0,
                               zero_bin_n=0.0)


def interactive(progress: bool | None) -> bool:
    """Show progress bars: as asked, else when stderr is a terminal."""
    if progress is None:
        return bool(getattr(sys.stderr, "isatty", lambda: False)())
    return bool(progress)


def provenance(calibration: Calibration, **extra) -> dict:
    """The ``FittedModel.meta`` of a fit on ``calibration``."""
    return {
        "name": extra.pop("name", ""),
        "synthetic": calibration.synthetic,
        "description": extra.pop("description", ""),
        "source": calibration.source,
        "tissue": calibration.tissue,
        "exclusions": tuple(calibration.exclusions),
        **extra,
    }
