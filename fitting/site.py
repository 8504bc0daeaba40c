"""The site effect of longitudinal sweeps from a sites x repeats campaign: simulate one,
fit :func:`models.site.site_model` to it with NUTS, and the method-of-moments reference.

Design of the simulated campaign (the simulator's own sites x repeats design): ``n_sites``
campaigns of the longitudinal direction, each with its own key (its own uneven surface)
and ``site_range_mm=0`` (every repeat of a condition on the same line, at every
stiffness), so each campaign contributes one site per condition.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np

from jaxpalp.grid import PAPER_STIFFNESSES
from jaxpalp.sim.campaign_io import CONDITIONS
from models.site import SiteFit, site_model

from .inference import nuts_sampler, run_nuts


def sites_campaign(
    key, *, n_sites: int = 8, n_repeats: int = 5,
    stiffnesses: Sequence[float] = PAPER_STIFFNESSES,
    conditions: Sequence[str] = CONDITIONS, progress: bool = False,
    zero_along_mm: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate a sites x repeats longitudinal campaign through the signal pipeline.

    Args:
        key: PRNG key; site s uses ``fold_in(key, s)``.
        n_sites: sites per condition (>= 2).
        n_repeats: sweeps per site and stiffness (>= 2).
        stiffnesses: stiffness levels (Nm/rad).
        conditions: condition names of ``jaxpalp.sim.campaign_io.CONDITIONS``.
        progress: a tqdm bar over the sites.
        zero_along_mm: where the sweeps detect their zero indentation, mm along the sweep
            (``jaxpalp.sim.Protocol.zero_along_mm``; 60: over the nodule).

    Returns:
        (prominence, depths_mm): F (N, NaN where the pipeline found no peak) of shape
        (n_sites, n_stiffness, n_conditions, n_repeats), and each condition's depth (mm,
        NaN: no nodule).
    """
    from jaxpalp.sim import campaign

    if int(n_sites) < 2 or int(n_repeats) < 2:
        raise ValueError(
            f"n_sites, n_repeats: expected integers >= 2, got {n_sites!r}, {n_repeats!r}"
        )
    sites = range(int(n_sites))
    if progress:
        from tqdm.auto import tqdm

        sites = tqdm(sites, desc="sites")
    out = []
    for s in sites:
        res = campaign(jax.random.fold_in(key, s), stiffnesses=stiffnesses,
                       conditions=conditions, n_trials=int(n_repeats),
                       directions=("longitudinal",), site_range_mm=0.0, progress=False,
                       protocol_overrides={"zero_along_mm": float(zero_along_mm)})
        ds = res.dataset.sel(direction="longitudinal")
        p = ds["prominence"].where(ds["valid"] > 0)
        out.append(np.asarray(p.transpose("stiffness", "condition", "trial").values, float))
        depths = np.asarray(ds["depth_mm"].values, float)
    return np.stack(out), depths


def _site_arrays(prominence: np.ndarray):
    a = np.asarray(prominence, float)
    if a.ndim != 4:
        raise ValueError(
            f"prominence: expected shape (n_sites, n_stiffness, n_conditions, n_repeats), "
            f"got {a.shape}"
        )
    n_s, n_k, n_c, n_r = a.shape
    if n_s < 2 or n_r < 2:
        raise ValueError(f"prominence: expected >= 2 sites and >= 2 repeats, got {a.shape}")
    # one row of sites per (site, condition): (n_s * n_c, n_k, n_r)
    rows = np.transpose(a, (0, 2, 1, 3)).reshape(n_s * n_c, n_k, n_r)
    cond = np.tile(np.arange(n_c), n_s)
    valid = np.isfinite(rows) & (rows > 0)
    log_f = np.where(valid, np.log(np.where(valid, rows, 1.0)), 0.0)
    return log_f, valid.astype(float), cond, valid


def anova_site_sd(prominence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Method-of-moments reference (one-way random-effects ANOVA on log F per condition and
    stiffness, pooled over stiffness): (between-site sd, within-site sd), (n_conditions,)."""
    a = np.asarray(prominence, float)
    la = np.where(np.isfinite(a) & (a > 0), np.log(np.where(a > 0, a, 1.0)), np.nan)
    n_r = a.shape[-1]
    within = np.nanmean(np.nanvar(la, axis=-1, ddof=1), axis=1)  # (site, cond)
    site_means = np.nanmean(la, axis=-1)  # (site, stiffness, cond)
    # a site's deviation, averaged over stiffness (the same factor at every stiffness)
    dev = site_means - np.nanmean(site_means, axis=0, keepdims=True)
    site_dev = np.nanmean(dev, axis=1)  # (site, cond)
    n_k = a.shape[1]
    w = np.nanmean(within, axis=0)
    between = np.maximum(np.nanvar(site_dev, axis=0, ddof=1) - w / (n_r * n_k), 0.0)
    return np.sqrt(between), np.sqrt(w)


def fit_site_effect(
    prominence: np.ndarray, depths_mm, stiffnesses, *, seed: int = 0,
    num_warmup: int = 500, num_samples: int = 500, progress: bool = False,
) -> SiteFit:
    """NUTS fit of :func:`models.site.site_model` to a sites x repeats campaign.

    Args:
        prominence: F (N), (n_sites, n_stiffness, n_conditions, n_repeats); NaN or <= 0
            (no peak) rows are left out of the likelihood.
        depths_mm: depth of each condition (NaN: no nodule), (n_conditions,).
        stiffnesses: the stiffness levels (Nm/rad), (n_stiffness,).
        seed: PRNG seed.
        num_warmup, num_samples: NUTS settings (one chain).
        progress: NumPyro's progress bar.

    Returns:
        A :class:`models.site.SiteFit` (posterior means; meta with the design, the
        divergences and the sweeps left out).

    Raises:
        ValueError: naming the argument, for a wrong shape or too few sites / repeats.
    """
    log_f, valid_f, cond, valid = _site_arrays(prominence)
    n_s, n_k, n_c, n_r = np.shape(prominence)
    depths = np.asarray(depths_mm, float)
    ks = np.asarray(stiffnesses, float)
    if depths.shape != (n_c,) or ks.shape != (n_k,):
        raise ValueError(
            f"depths_mm, stiffnesses: expected shapes ({n_c},), ({n_k},), got "
            f"{depths.shape}, {ks.shape}"
        )

    def model(lf, v, c):
        site_model(lf, v, c, n_conditions=n_c, n_stiffness=n_k)

    mcmc = nuts_sampler(model, num_warmup=num_warmup, num_samples=num_samples,
                        progress=progress)
    res = run_nuts(mcmc, (log_f, valid_f, cond), jax.random.PRNGKey(seed),
                   sites=("sigma", "omega"))
    sig = res.draws["sigma"].reshape(-1, n_c)
    om = res.draws["omega"].reshape(-1, n_c, n_k)
    meta = {"design": {"n_sites": int(n_s), "n_repeats": int(n_r)},
            "sweeps_left_out": int(np.sum(~valid)), "sampler": "nuts", **res.info}
    return SiteFit(depths, ks, sig.mean(0), sig.std(0), om.mean(0), meta=meta)
