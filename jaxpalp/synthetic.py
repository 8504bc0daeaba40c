"""A synthetic, paper-like sensor model (NOT measured data).

These closed-form prominence densities mimic the shapes reported in the paper
(Fig. 6, 11, 13): longitudinal prominences of a fraction of a newton that fall with
depth and whose spread depends non-monotonically on the stiffness K (with the sharpest
stiffness moving with depth, so that the stiffness choice matters); lateral prominences
that separate "nodule" from "no nodule" best near K = 0.68 Nm/rad but overlap across
depths. Each cell is a two-component Gaussian mixture: a main mode and a wider, lighter
mode standing for the occasional stick-slip-disturbed sweep.

They exist so that the controller, the demo and the tests have a sensor model before a
fitted one is available; ``jaxpalp/data/synthetic_table_v1.json`` is this module's
output on ``Grid.paper()`` (``test_shipped_synthetic_tables_are_the_generator_output`` in
``tests/test_demo_cli.py`` checks that they agree).
"""

from __future__ import annotations

import numpy as np

from .grid import Grid
from .sensor import MixtureTable

#: Weight of the wide (disturbed-sweep) component in every cell.
OUTLIER_WEIGHT = 0.1


def _longitudinal(d: np.ndarray, k: np.ndarray):
    """Main-mode mean and sd (N) of the longitudinal prominence at depth d (mm), K (Nm/rad)."""
    mean = 0.04 + 0.42 * np.exp(-(d - 2.0) / 2.6) * (0.85 + 0.5 * (k - 0.65))
    k_best = 0.70 + 0.03 * (d - 2.0)  # the sharpest stiffness moves with depth
    rel = 0.05 + 0.9 * ((k - k_best) / 0.3) ** 2 + 0.02 * (d - 2.0) / 6.0
    return mean, rel * mean + 0.004


def _lateral(d: np.ndarray, k: np.ndarray):
    """Main-mode mean and sd (N) of the lateral prominence."""
    mean = 0.75 + 0.35 * np.exp(-(d - 2.0) / 3.0) + 0.3 * (k - 0.65)
    sd = 0.10 + 1.6 * (k - 0.68) ** 2 + 0.01 * (d - 2.0)
    return mean, sd


def synthetic_table(grid: Grid, direction: str) -> MixtureTable:
    """The synthetic mixture table of one direction on ``grid``.

    Args:
        grid: depth / stiffness grid.
        direction: "lateral" or "longitudinal".

    Returns:
        A two-component Gaussian ``MixtureTable`` of shape
        (n_stiffness, n_depth + 1, 2); the last cell is "no nodule".
    """
    d = grid.depths[None, :]
    k = grid.stiffnesses[:, None]
    if direction == "longitudinal":
        mean, sd = _longitudinal(d, k)
        nn_mean = 0.015 + 0.01 * (k - 0.65)
        nn_sd = 0.008 + 0.0 * k
    elif direction == "lateral":
        mean, sd = _lateral(d, k)
        nn_mean = 0.12 + 0.1 * (k - 0.65)
        nn_sd = 0.045 + 0.5 * (k - 0.68) ** 2
    else:
        raise ValueError(f"direction: expected 'lateral' or 'longitudinal', got {direction!r}")
    mean = np.concatenate([mean, nn_mean], axis=1)
    sd = np.concatenate([sd, nn_sd], axis=1)
    means = np.stack([mean, mean * 1.05], axis=-1)
    scales = np.stack([sd, 2.5 * sd], axis=-1)
    weights = np.broadcast_to(np.array([1 - OUTLIER_WEIGHT, OUTLIER_WEIGHT]), means.shape)
    return MixtureTable(weights, means, scales, family="normal")
