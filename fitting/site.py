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

from .config import SITE_NUTS, NUTSConfig
from .inference import nuts_sampler, run_nuts


def sites_campaign(
    key, *, n_sites: int = 8, n_repeats: int = 5,
    stiffnesses: Sequence[float] = PAPER_STIFFNESSES,
    conditions: Sequence[str] = CONDITIONS, progress: bool = False,
    zero_along_mm: float = 0.0, with_width: bool = False,
) -> tuple[np.ndarray, ...]:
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
        with_width: also return the sweeps' peak widths.

    Returns:
        (prominence, depths_mm): F (N, NaN where the pipeline found no peak) of shape
        (n_sites, n_stiffness, n_conditions, n_repeats), and each condition's depth (mm,
        NaN: no nodule); with ``with_width``, the peak widths W (mm, same shape) third.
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
    out, widths = [], []
    for s in sites:
        res = campaign(jax.random.fold_in(key, s), stiffnesses=stiffnesses,
                       conditions=conditions, n_trials=int(n_repeats),
                       directions=("longitudinal",), site_range_mm=0.0, progress=False,
                       protocol_overrides={"zero_along_mm": float(zero_along_mm)})
        ds = res.dataset.sel(direction="longitudinal")
        p = ds["prominence"].where(ds["valid"] > 0)
        out.append(np.asarray(p.transpose("stiffness", "condition", "trial").values, float))
        w = ds["peak_width_mm"].where(ds["valid"] > 0)
        widths.append(np.asarray(w.transpose("stiffness", "condition", "trial").values, float))
        depths = np.asarray(ds["depth_mm"].values, float)
    return (np.stack(out), depths) + ((np.stack(widths),) if with_width else ())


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
    nuts: NUTSConfig = SITE_NUTS, progress: bool = False,
) -> SiteFit:
    """NUTS fit of :func:`models.site.site_model` to a sites x repeats campaign.

    Args:
        prominence: F (N), (n_sites, n_stiffness, n_conditions, n_repeats); NaN or <= 0
            (no peak) rows are left out of the likelihood.
        depths_mm: depth of each condition (NaN: no nodule), (n_conditions,).
        stiffnesses: the stiffness levels (Nm/rad), (n_stiffness,).
        seed: PRNG seed.
        nuts: the sampler's settings (:class:`fitting.config.NUTSConfig`; default
            :data:`fitting.config.SITE_NUTS`, one chain of 500 + 500).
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

    mcmc = nuts_sampler(model, nuts, progress=progress)
    res = run_nuts(mcmc, (log_f, valid_f, cond), jax.random.PRNGKey(seed),
                   sites=("sigma", "omega"))
    sig = res.draws["sigma"].reshape(-1, n_c)
    om = res.draws["omega"].reshape(-1, n_c, n_k)
    meta = {"design": {"n_sites": int(n_s), "n_repeats": int(n_r)},
            "sweeps_left_out": int(np.sum(~valid)), "sampler": "nuts", **res.info}
    return SiteFit(depths, ks, sig.mean(0), sig.std(0), om.mean(0), meta=meta)


def campaign_site_arrays(ds, var: str = "prominence"
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The sites x repeats array of a campaign's longitudinal sweeps, from its ``site`` and
    ``repeat`` coordinates (a ``sites:S,R`` campaign: ``jaxpalp calibrate --protocol
    sites:S,R``, or :func:`sites_dataset`), or None if it has fewer than 2 lines with
    repeats (or no variable ``var``).

    Returns:
        (values, depths_mm, stiffnesses): ``var`` (F in N by default; NaN where not valid)
        of shape (n_sites, n_stiffness, n_conditions, n_repeats), each condition's depth
        (mm, NaN: no nodule) and the stiffness levels (Nm/rad), as :func:`fit_site_effect`
        takes them.
    """
    if ("site" not in ds.coords or "repeat" not in ds.coords or var not in ds
            or "longitudinal" not in ds["direction"].values.astype(str)):
        return None
    lon = ds.sel(direction="longitudinal")
    p = lon[var].transpose("stiffness", "condition", "trial")
    if "valid" in lon:
        p = p.where(lon["valid"].transpose(*p.dims).astype(bool))
    site = np.asarray(lon["site"].values, np.int64)
    rep = np.asarray(lon["repeat"].values, np.int64)
    if site.min(initial=0) < 0 or rep.min(initial=0) < 0:
        return None
    n_s, n_r = int(site.max(initial=-1)) + 1, int(rep.max(initial=-1)) + 1
    if n_s < 2 or n_r < 2:
        return None
    vals = np.asarray(p.values, float)
    out = np.full((n_s, vals.shape[0], vals.shape[1], n_r), np.nan)
    for t in range(vals.shape[-1]):
        out[site[t], :, :, rep[t]] = vals[:, :, t]
    return (out, np.asarray(lon["depth_mm"].values, float),
            np.asarray(lon["stiffness"].values, float))


def fit_campaign_site_effect(ds, *, seed: int = 0, nuts: NUTSConfig = SITE_NUTS,
                             progress: bool = False) -> SiteFit | None:
    """:func:`fit_site_effect` on a campaign's repeated longitudinal lines
    (:func:`campaign_site_arrays`), or None where the campaign has none (its ``meta``
    records the design and the ANOVA reference, :func:`anova_site_sd`)."""
    arrays = campaign_site_arrays(ds)
    if arrays is None:
        return None
    prom, depths, ks = arrays
    fit = fit_site_effect(prom, depths, ks, seed=seed, nuts=nuts, progress=progress)
    between, within = anova_site_sd(prom)
    meta = dict(fit.meta, anova_between_sd=[float(v) for v in between],
                anova_within_sd=[float(v) for v in within],
                campaign=str(ds.attrs.get("design", "")))
    return SiteFit(fit.depths_mm, fit.stiffnesses, fit.sigma, fit.sigma_sd, fit.omega,
                   fit.direction, meta)


def log_mean_curves(model, grid, direction: str, n_draws: int = 64) -> np.ndarray:
    """log of the mean of F (the mixture of the components' locations, before any
    truncation at 0 N) per posterior draw, stiffness and nodule depth of ``grid``:
    shape (n_draws, n_stiffness, n_depth) (``models.table.draw_tables``)."""
    from models.table import draw_tables

    out = []
    for t in draw_tables(model, grid, direction, n_draws):
        w, loc, scale = (np.asarray(a, float) for a in (t.weights, t.means, t.scales))
        m = np.exp(loc + 0.5 * scale**2) if t.family == "lognormal" else loc
        out.append(np.log(np.maximum(np.sum(w * m, axis=-1)[:, :-1], 1e-12)))
    return np.stack(out)


def curve_variance(model, site: SiteFit, n_draws: int = 64) -> np.ndarray:
    """Per condition of ``site``, the posterior variance of log F's mean
    (:func:`log_mean_curves`) under ``model`` in the site's direction (over ``n_draws``
    of its draws, averaged over the site fit's stiffness levels; 0 for no nodule): what a
    few sweeps leave unknown of the moved curve, or a fit's campaign of its own. A
    session's sweeps share it, as they share their line's factor, so it belongs in the
    belief's shared factor (``SiteFit.curve_var``), not only in each sweep's predictive
    table.

    Args:
        model: a ``models.FittedModel`` with posterior draws.
        site: the site effect whose conditions and direction it is computed for.
        n_draws: the posterior draws used (``models.table.draw_tables``).
    """
    from jaxpalp.grid import Grid

    d = np.asarray(site.depths_mm, float)
    nod = np.flatnonzero(np.isfinite(d))
    ks = np.sort(np.asarray(site.stiffnesses, float))
    order = np.argsort(d[nod])
    grid = Grid(d[nod][order], ks, k_detect=float(ks[0]))
    means = log_mean_curves(model, grid, site.direction, n_draws)
    var = np.var(means, axis=0).mean(axis=0)  # (nodule conditions,), sorted
    out = np.zeros(d.shape)
    out[nod[order]] = var
    return out


def sites_dataset(
    key, *, n_sites: int, n_repeats: int, stiffnesses: Sequence[float] = PAPER_STIFFNESSES,
    conditions: Sequence[str] = CONDITIONS, phantom_overrides: dict | None = None,
    surface_overrides: dict | None = None, protocol_overrides: dict | None = None,
    progress: bool = False,
):
    """A simulated sites x repeats campaign as one campaign Dataset (what ``jaxpalp
    calibrate --protocol sites:S,R`` gives a lab): longitudinal site s is the simulator
    campaign of ``fold_in(key, s)`` (its own surface) with ``site_range_mm=0`` and
    ``n_repeats`` trials, so every repeat of a condition sweeps one line (trial = s * R +
    r, with the ``site`` and ``repeat`` coordinates of that design); the lateral sweeps
    are one campaign of S x R trials (``fold_in(key, -1)``) at the paper's lateral shifts,
    each trial its own site.

    Args:
        key: PRNG key.
        n_sites, n_repeats: S, R (>= 1 each).
        stiffnesses, conditions: the campaign's axes.
        phantom_overrides, surface_overrides, protocol_overrides: the tissue and protocol
            (``jaxpalp.sim.campaign``'s).
        progress: a tqdm bar over the sites.
    """
    import xarray as xr

    from jaxpalp.sim import campaign

    if int(n_sites) < 1 or int(n_repeats) < 1:
        raise ValueError(f"n_sites, n_repeats: expected integers >= 1, got {n_sites!r}, "
                         f"{n_repeats!r}")
    n_r, n_t = int(n_repeats), int(n_sites) * int(n_repeats)
    common = dict(stiffnesses=stiffnesses, conditions=conditions, progress=False,
                  phantom_overrides=phantom_overrides, surface_overrides=surface_overrides,
                  protocol_overrides=protocol_overrides)
    sites = range(int(n_sites))
    if progress:
        from tqdm.auto import tqdm

        sites = tqdm(sites, desc="sites")
    parts = []
    for s in sites:
        res = campaign(jax.random.fold_in(key, s), n_trials=n_r, directions=("longitudinal",),
                       site_range_mm=0.0, **common)
        ds = res.dataset.drop_vars(["site", "repeat"])
        parts.append(ds.assign_coords(trial=np.arange(s * n_r, (s + 1) * n_r)))
    lon = xr.concat(parts, dim="trial", data_vars="minimal", coords="minimal",
                    compat="override", combine_attrs="override")
    lat = campaign(jax.random.fold_in(key, 2**20), n_trials=n_t, directions=("lateral",),
                   **common).dataset
    lat_site = np.asarray(lat["site"].values, np.int64)
    lat = lat.drop_vars(["site", "repeat"]).assign_coords(trial=np.arange(n_t))
    out = xr.concat([lat, lon], dim="direction", data_vars="minimal", coords="minimal",
                    compat="override", combine_attrs="override")
    t = np.arange(n_t)
    site = np.stack([lat_site[0], t // n_r])
    rep = np.stack([np.zeros(n_t, np.int64), t % n_r])
    out = out.assign_coords(site=(("direction", "trial"), site),
                            repeat=(("direction", "trial"), rep))
    out.attrs["design"] = f"sites:{int(n_sites)},{n_r}"
    return out
