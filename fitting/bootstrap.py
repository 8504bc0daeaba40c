"""Bootstrap intervals of the transfer studies' summary ratios.

:func:`ratio_interval`: the ratio of the mean RMSE of a transferred model's few-shot draws
to the mean RMSE of the full refits, over folds, with a percentile bootstrap interval that
resamples the draws within each fold (the refits held fixed). Plain numpy.
"""

from __future__ import annotations

import numpy as np


def ratio_interval(n_rmse: list[list[float]], refit_rmse: list[float], *, n_boot: int = 4000,
                   level: float = 0.9, seed: int = 0) -> tuple[float, float, float]:
    """Ratio mean(transferred) / mean(refit) and a bootstrap interval.

    The few-shot draws are resampled within each fold (with replacement); the folds'
    refits are fixed (their spread is reported by fold beside it).

    Args:
        n_rmse: per fold, the RMSE of each few-shot draw (mm).
        refit_rmse: per fold, the full refit's RMSE (mm).

    Returns:
        (ratio, low, high).
    """
    rng = np.random.default_rng(seed)
    draws = [np.asarray(d, float) for d in n_rmse]
    den = float(np.mean(refit_rmse))
    ratio = float(np.mean([d.mean() for d in draws])) / den
    boot = np.mean([d[rng.integers(0, d.size, (n_boot, d.size))].mean(axis=1)
                    for d in draws], axis=0) / den
    a = (1 - level) / 2
    return ratio, float(np.quantile(boot, a)), float(np.quantile(boot, 1 - a))
