"""The peak-width term of longitudinal sweeps from a sites x repeats campaign: NUTS on
:func:`models.width.width_model`.

The campaign is the site effect's (``jaxpalp calibrate --protocol sites:S,R``, or
``fitting.site.sites_dataset``) with each sweep's ``peak_width_mm``; its lines are its
(site, nodule condition) pairs, each swept at every stiffness ``R`` times.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from models.width import WidthFit, width_model

from .config import SITE_NUTS, NUTSConfig
from .inference import nuts_sampler, run_nuts
from .site import campaign_site_arrays


def line_arrays(width_mm: np.ndarray, prominence: np.ndarray, depths_mm, log_f_ref=None):
    """The model's arrays from sites x repeats arrays of W and F (module docstring).

    Args:
        width_mm, prominence: W (mm) and F (N), (n_sites, n_stiffness, n_conditions,
            n_repeats); NaN or <= 0: not observed.
        depths_mm: each condition's depth (NaN: no nodule), (n_conditions,).
        log_f_ref: the log F a line's dF is measured from, per (stiffness, condition),
            (n_stiffness, n_conditions), finite at the nodule conditions: the belief's
            log F at site node 0 of the likelihood model the term goes with
            (:func:`log_f_reference`). None: the mean log F of the campaign's own lines,
            right only where the model's curve was fitted on these lines.

    Returns:
        (log_w (n_lines, n_k, n_r), valid, condition index of each line into the nodule
        conditions, dF per line, the nodule conditions' depths in increasing order).

    Raises:
        ValueError: naming the argument, for mismatched shapes, or fewer than 2 lines with
            a width.
    """
    w = np.asarray(width_mm, float)
    f = np.asarray(prominence, float)
    d = np.asarray(depths_mm, float)
    if w.ndim != 4 or w.shape != f.shape or d.shape != (w.shape[2],):
        raise ValueError(f"width_mm, prominence, depths_mm: expected two arrays of one shape "
                         f"(n_sites, n_stiffness, n_conditions, n_repeats) and a depth per "
                         f"condition, got {w.shape}, {f.shape}, {d.shape}")
    nod = np.flatnonzero(np.isfinite(d))
    nod = nod[np.argsort(d[nod])]
    if log_f_ref is not None:
        ref = np.asarray(log_f_ref, float)
        if ref.shape != w.shape[1:3] or not np.all(np.isfinite(ref[:, nod])):
            raise ValueError(f"log_f_ref: expected finite values of shape {w.shape[1:3]} "
                             f"(stiffness, condition) at the nodule conditions, got "
                             f"{ref.shape}")
    ok = np.isfinite(w) & (w > 0) & np.isfinite(f) & (f > 0)
    lw = np.log(np.where(ok, w, 1.0))
    lf = np.log(np.where(ok, f, 1.0))
    # a line's dF: its sweeps' mean deviation of log F from the reference per (stiffness,
    # condition), the model's curve or else the mean of the campaign's lines
    with np.errstate(invalid="ignore"):
        cond_mean = (np.where(ok, lf, 0.0).sum(axis=(0, 3)) / np.maximum(ok.sum(axis=(0, 3)), 1)
                     if log_f_ref is None else np.nan_to_num(ref))
        dev = np.where(ok, lf - cond_mean[None, :, :, None], 0.0)
        n_line = ok.sum(axis=(1, 3))  # (site, cond)
        df = dev.sum(axis=(1, 3)) / np.maximum(n_line, 1)
    rows = [(s, j) for s in range(w.shape[0]) for j, c in enumerate(nod) if n_line[s, c] > 0]
    if len(rows) < 2:
        raise ValueError("width_mm: expected at least 2 lines with a peak width")
    log_w = np.stack([lw[s, :, nod[j], :] for s, j in rows])
    valid = np.stack([ok[s, :, nod[j], :] for s, j in rows])
    cond = np.asarray([j for _, j in rows], np.int32)
    delta = np.asarray([df[s, nod[j]] for s, j in rows])
    return log_w, valid, cond, delta, d[nod]


def log_f_reference(model, site, depths_mm, stiffnesses) -> np.ndarray:
    """The belief's log F at site node 0 per (stiffness, condition): mu_K(cell) of
    :mod:`jaxpalp.site`, log E[F] of ``model``'s longitudinal table minus (s^2 + omega^2) / 2
    with the site effect ``site`` (a ``models.SiteFit``).

    The site node z of a session is measured from this curve, so a width term's dF must
    be (:func:`line_arrays`): measured from its own campaign's lines instead, the term's
    mean log W takes up gamma times those lines' mean site factor, which the model's curve
    does not share where it was fitted on other sweeps (the shipped models: the curve on
    one campaign, the width on a sites campaign).

    Args:
        model: the likelihood model (``models.FittedModel``).
        site: its site effect.
        depths_mm: each condition's depth (NaN: no nodule), (n_conditions,).
        stiffnesses: the stiffness levels (Nm/rad), (n_stiffness,).

    Returns:
        (n_stiffness, n_conditions), NaN at the no-nodule conditions.
    """
    from jaxpalp.grid import Grid
    from models.table import predictive_table

    d = np.asarray(depths_mm, float)
    ks = np.asarray(stiffnesses, float)
    nod = np.flatnonzero(np.isfinite(d))
    if nod.size == 0:
        raise ValueError("depths_mm: expected at least one nodule condition")
    order = nod[np.argsort(d[nod])]
    k_order = np.argsort(ks)
    grid = Grid(d[order], ks[k_order], k_detect=float(ks.min()))
    table = predictive_table(model, grid, "longitudinal", 32)
    mu = np.asarray(site.site_effect(table, grid.depths, grid.stiffnesses).within.means,
                    float)[..., 0]  # (K sorted, n_depth + 1)
    out = np.full((ks.size, d.size), np.nan)
    out[np.ix_(k_order, order)] = mu[:, :-1]
    return out


def fit_width(width_mm, prominence, depths_mm, stiffnesses, *, log_f_ref=None,
              seed: int = 0, nuts: NUTSConfig = SITE_NUTS,
              progress: bool = False) -> WidthFit:
    """NUTS fit of :func:`models.width.width_model` (arguments as :func:`line_arrays`;
    ``stiffnesses``: the levels, (n_stiffness,)).

    Returns:
        A :class:`models.width.WidthFit`: posterior means, per condition gamma, the line
        sd sqrt(E[tau^2]) and the mean curve's posterior variance (averaged over the
        stiffness levels) as ``shift_var``: the curve's uncertainty is shared by every
        sweep of a session, as the line's residual is (meta: the design, the sampler's
        diagnostics).
    """
    log_w, valid, cond, delta, depths = line_arrays(width_mm, prominence, depths_mm,
                                                    log_f_ref)
    ks = np.asarray(stiffnesses, float)
    if ks.shape != (log_w.shape[1],):
        raise ValueError(f"stiffnesses: expected {log_w.shape[1]} levels, got {ks.shape}")
    order = np.argsort(ks)
    log_w, valid, ks = log_w[:, order], valid[:, order], ks[order]

    def model(lw, v, c, df):
        width_model(lw, v, c, df, n_conditions=depths.size, n_stiffness=ks.size)

    # chains start at no line effect, no site share and the conditions' campaign means:
    # NumPyro's uniform start would put the (centred) line effects far out of their scale
    n_c = depths.size
    with np.errstate(invalid="ignore"):
        start = np.stack([np.nanmean(np.where(valid[cond == c], log_w[cond == c], np.nan),
                                     axis=(0, 2)) for c in range(n_c)])
    init = {"mean": np.nan_to_num(start, nan=float(np.mean(log_w[valid]))),
            "u": np.zeros(log_w.shape[0]), "gamma": np.zeros(n_c),
            "line_sd_z": np.zeros(n_c)}
    mcmc = nuts_sampler(model, nuts, progress=progress, init_values=init)
    res = run_nuts(mcmc, (log_w, valid, cond, delta), jax.random.PRNGKey(seed),
                   sites=("mean", "gamma", "line_sd", "within_sd"))
    flat = {k: v.reshape((-1,) + v.shape[2:]) for k, v in res.draws.items()}
    post = {k: v.mean(0) for k, v in flat.items()}
    # the mean curve's posterior uncertainty is shared by every sweep of a session, as the
    # line's residual is: it widens the line sd per condition (a few lines calibrate the
    # curve loosely)
    shift_var = flat["mean"].var(0).mean(-1)
    line_sd = np.sqrt(np.mean(flat["line_sd"] ** 2, axis=0))
    mean_var = float(np.mean(shift_var))
    meta = {"design": {"n_lines": int(log_w.shape[0]), "n_repeats": int(log_w.shape[2])},
            "sweeps": int(valid.sum()), "sampler": "nuts",
            "line_sd_posterior_mean": [float(v) for v in post["line_sd"]],
            "gamma_posterior_sd": [float(v) for v in flat["gamma"].std(0)],
            "mean_posterior_sd": float(np.sqrt(mean_var)), **res.info}
    return WidthFit(depths, ks, post["mean"], post["gamma"], line_sd,
                    post["within_sd"], meta, shift_var)


def fit_campaign_width(ds, model=None, site=None, *, seed: int = 0,
                       nuts: NUTSConfig = SITE_NUTS, progress: bool = False
                       ) -> WidthFit | None:
    """:func:`fit_width` on a campaign's repeated longitudinal lines, or None where the
    campaign has no repeated lines or no peak widths (``peak_width_mm``); with the
    likelihood model and its site effect (``model``, ``site``), each line's dF is measured
    from the model's curve (:func:`log_f_reference`)."""
    w = campaign_site_arrays(ds, "peak_width_mm")
    f = campaign_site_arrays(ds)
    if w is None or f is None or not np.isfinite(w[0]).any():
        return None
    ref = (None if model is None or site is None
           else log_f_reference(model, site, w[1], w[2]))
    fit = fit_width(w[0], f[0], w[1], w[2], log_f_ref=ref, seed=seed, nuts=nuts,
                    progress=progress)
    return dataclasses.replace(fit, meta=dict(fit.meta, campaign=str(ds.attrs.get("design",
                                                                                   ""))))


#: Prior sd of the transfer's tissue shift of the mean log W (its level, and its slope over
#: the calibrated depth range).
SHIFT_PRIOR_SD = (0.2, 0.1)


def _transfer_model(base, depth_z, line, line_sd, within_sd, log_w, *, n_lines: int):
    import numpyro
    import numpyro.distributions as dist

    a = numpyro.sample("level", dist.Normal(0.0, SHIFT_PRIOR_SD[0]))
    b = numpyro.sample("slope", dist.Normal(0.0, SHIFT_PRIOR_SD[1]))
    with numpyro.plate("line", n_lines):
        u = numpyro.sample("u", dist.Normal(0.0, 1.0)) * line_sd
    numpyro.sample("obs", dist.Normal(base + a + b * depth_z + u[line], within_sd).to_event(1),
                   obs=log_w)


def _line_anchors(source, cal, use, line, n_lines: int, sig, log_f_ref, f_within_sd):
    """Per line of :func:`transfer_width`: dF (0 where not anchored), the line error's sd,
    and how many lines were anchored (a line with no sweep of a finite F > 0 is not)."""
    d, ks = cal.depth_mm[use], cal.stiffness_nm_per_rad[use]
    g, tau = source.gamma_on(d), source.tau_on(d)  # per row (a line's rows: one depth)
    free = np.sqrt(tau**2 + (g * sig) ** 2)  # the site factor integrated
    df = np.zeros(n_lines)
    sd = np.asarray([free[line == j].mean() for j in range(n_lines)])
    if log_f_ref is None:
        return df, sd, 0
    f = np.asarray(cal.prominence_n, float)[use]
    ud, uk = np.unique(d), np.unique(ks)
    rows = (np.searchsorted(uk, ks), np.searchsorted(ud, d))

    def per_row(table_of):  # a (stiffness, depth) table of the rows' levels, at each row
        t = np.asarray(table_of(ud, uk), float)
        if t.shape != (uk.size, ud.size):
            raise ValueError(f"log_f_ref, f_within_sd: expected a table of shape "
                             f"{(uk.size, ud.size)} (stiffness, depth), got {t.shape}")
        return t[rows]

    ref = per_row(log_f_ref)
    om = np.zeros_like(d) if f_within_sd is None else per_row(f_within_sd)
    ok = np.isfinite(f) & (f > 0) & np.isfinite(ref)
    dev = np.where(ok, np.log(np.where(ok, f, 1.0)) - np.where(ok, ref, 0.0), 0.0)
    n = 0
    for j in range(n_lines):
        m = ok & (line == j)
        if m.any():
            df[j] = dev[m].mean()
            sd[j] = np.sqrt(np.mean(tau[m] ** 2 + g[m] ** 2 * np.mean(om[m] ** 2) / m.sum()))
            n += 1
    return df, sd, n


def _curve_follow(source: WidthFit, log_f_ref, source_log_f_ref, depths, ks) -> np.ndarray:
    """gamma(d) (mu_moved - mu_source) per (stiffness, depth) of increasing ``depths`` and
    ``ks``: what the moved width follows of the moved curve (:func:`transfer_width`); 0
    where either curve is not given."""
    depths, ks = np.asarray(depths, float), np.asarray(ks, float)
    if log_f_ref is None or source_log_f_ref is None:
        return np.zeros((ks.size, depths.size))
    moved = np.asarray(log_f_ref(depths, ks), float)
    src = np.asarray(source_log_f_ref(depths, ks), float)
    if moved.shape != (ks.size, depths.size) or src.shape != moved.shape:
        raise ValueError(f"log_f_ref, source_log_f_ref: expected tables of shape "
                         f"{(ks.size, depths.size)} (stiffness, depth), got {moved.shape} "
                         f"and {src.shape}")
    return source.gamma_on(depths)[None, :] * (moved - src)


def transfer_width(source: WidthFit, cal, sigma_of_depth=None, *, log_f_ref=None,
                   source_log_f_ref=None, f_within_sd=None, seed: int = 0,
                   nuts: NUTSConfig = SITE_NUTS) -> WidthFit | None:
    """The source's peak-width term moved to a new tissue by its labelled sweeps' widths.

    The new tissue's mean log W is the source's, moved with the moved curve by the width's
    share of it, plus a level and a slope over the calibrated depths::

        m_new(d, K) = m_src(d, K) + gamma(d) (mu_new(d, K) - mu_src(d, K)) + a + b dz,

    dz = (d - centre) / half-range, mu the curves at site node 0 (``log_f_ref`` and
    ``source_log_f_ref``; the follow term is 0 without both), a and b with weak normal
    priors (:data:`SHIFT_PRIOR_SD`); every other parameter (the width's share of the site
    factor, the line and within-line sd) is the source's. The follow term puts the moved
    curve's error at each (depth, stiffness) into the width by gamma, where the belief's
    site factor expects it (``models.width.WidthFit.width_effect``): with a and b alone the
    width follows the curve's error only in its mean over the levels the sweeps took, and
    the error's part that changes with stiffness is left in the width, unstated
    (docs/transfer.md, "The site in the transfer"). The tissue's own change of log W
    follows its change of log F by about gamma too (measured on the simulator's tissues,
    docs/results.md). The sweeps of one line (``Calibration.site_groups``) share one line
    error, integrated by NUTS with a and b:

    - anchored (``log_f_ref``, what ``fitting.transfer.transfer`` does): the line's dF is
      the mean over its sweeps of log F minus the moved model's curve at site node 0, as
      :func:`line_arrays` measures it for a fit; the line's W is shifted by gamma dF and its
      error has sd sqrt(tau^2 + gamma^2 omega_F^2 / n) (gamma and tau at the line's depth,
      :meth:`models.width.WidthFit.gamma_on`; dF's own noise, ``f_within_sd``
      over the line's n sweeps). The moved m is then the mean log W at the moved curve's
      node 0, so where that curve errs, m errs by gamma times it, along the belief's site
      factor (``models.width.WidthFit.width_effect``);
    - without: the line's site factor is not known, and its width share is integrated with
      the residual, sd sqrt(tau^2 + (gamma sigma)^2).

    The moved term adds, per condition, the posterior variance of its shift a + b dz to
    the source's ``shift_var``: the shift's uncertainty is shared by every sweep of a
    session, as the line's residual is.

    Args:
        source: the source model's term.
        cal: the new tissue's labelled sweeps (``Calibration`` with ``width_mm``).
        sigma_of_depth: the site effect's sigma at each row's depth (a callable of depths
            in mm, e.g. ``SiteFit.sigma_on``'s values without the no-nodule entry); None:
            no site factor in the line error. Used for the lines without an anchor.
        log_f_ref: the moved model's log F at site node 0, a callable of (depths mm,
            stiffnesses Nm/rad), both increasing, that returns a (stiffness, depth) table
            (as :func:`log_f_reference` does); None: not anchored.
        source_log_f_ref: the source model's log F at site node 0 with the source's own
            site effect, the curve ``source`` was anchored on, a callable as ``log_f_ref``;
            None: the width does not follow the moved curve (a and b alone).
        f_within_sd: the within-line sd of log F, a callable of the same arguments and
            table shape (``SiteFit.omega_on`` without the no-nodule cell); None: 0.
        seed: PRNG seed.

    Returns:
        The moved :class:`WidthFit` (``meta["transfer"]``: a, b posterior means and sds,
        rows and lines used), or None where ``cal`` has no longitudinal nodule rows with a
        width.
    """
    if cal.width_mm is None:
        return None
    lon = cal.direction == "longitudinal"
    use = lon & np.isfinite(cal.depth_mm) & np.isfinite(cal.width_mm)
    if not np.any(use):
        return None
    d = cal.depth_mm[use]
    ks = cal.stiffness_nm_per_rad[use]
    groups = cal.site_groups()[use]
    _, line = np.unique(groups, return_inverse=True)
    lo, hi = float(source.depths_mm[0]), float(source.depths_mm[-1])
    centre, half = 0.5 * (lo + hi), max(0.5 * (hi - lo), 1e-9)
    grid_d, grid_k = np.unique(d), np.unique(ks)
    follow = _curve_follow(source, log_f_ref, source_log_f_ref, grid_d, grid_k)
    loc = source.loc_on(grid_d, grid_k)[:, :-1] + follow  # (K, depth)
    base = loc[np.searchsorted(grid_k, ks), np.searchsorted(grid_d, d)]
    sig = np.zeros_like(d) if sigma_of_depth is None else np.asarray(sigma_of_depth(d), float)
    n_lines = int(line.max()) + 1
    # the lines' dF (0 where not anchored) and line error sd
    df_of_line, line_sd_of_line, anchored = _line_anchors(
        source, cal, use, line, n_lines, sig, log_f_ref, f_within_sd)
    base = base + source.gamma_on(d) * df_of_line[line]
    within = source._in_k(ks, np.asarray(source.within_sd, float)).ravel()

    def model(*args):
        _transfer_model(*args, n_lines=n_lines)

    mcmc = nuts_sampler(model, nuts)
    res = run_nuts(mcmc, (base, (d - centre) / half, line, line_sd_of_line, within,
                          np.log(cal.width_mm[use])),
                   jax.random.PRNGKey(seed), sites=("level", "slope"))
    a = res.draws["level"].ravel()
    b = res.draws["slope"].ravel()
    dz = (np.asarray(source.depths_mm, float) - centre) / half
    follow_c = _curve_follow(source, log_f_ref, source_log_f_ref, source.depths_mm,
                             source.stiffnesses).T  # (condition, stiffness) as source.mean
    mean = np.asarray(source.mean, float) + follow_c + a.mean() + b.mean() * dz[:, None]
    meta = dict(source.meta, transfer={
        "level": [float(a.mean()), float(a.std())], "slope": [float(b.mean()), float(b.std())],
        "follows_curve": bool(log_f_ref is not None and source_log_f_ref is not None),
        "curve_follow_rms": float(np.sqrt(np.mean(follow_c**2))),
        "rows": int(use.sum()), "lines": n_lines, "anchored_lines": anchored,
        "sampler": "nuts", **res.info})
    shift = np.var(a[:, None] + b[:, None] * dz[None, :], axis=0)
    if source.shift_var is not None:
        shift = shift + np.asarray(source.shift_var, float)
    return WidthFit(source.depths_mm, source.stiffnesses, mean, source.gamma, source.line_sd,
                    source.within_sd, meta, shift)
