"""Transfer a fitted likelihood model to a new tissue, and learn the population prior of the
tissue-level parameters from several source tissues (the package docstring has the tour).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import numpy as np

from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.hierarchical import (
    N_TISSUE,
    PopulationPrior,
    apply_tissue_theta,
    check_spec,
    default_population,
)
from models.mixture import unpack
from models.position import position_fit_of, with_position_fit
from models.site import SiteFit, site_fit_of, with_site_fit
from models.width import width_fit_of, with_width_fit

from .._prepare import cell_counts, interactive, provenance
from ..config import POPULATION_SVI, TRANSFER_NUTS, TRANSFER_SVI, NUTSConfig, SVIConfig
from ..site import curve_variance
from .hierarchy import fit_tissues
from .inputs import MIN_SWEEPS, check_compatible
from .population import check_populations, population_of

__all__ = ["METHODS", "POPULATION_METHODS", "learn_population", "transfer"]

METHODS = ("svi", "nuts")
#: How :func:`learn_population` learns a population prior: the joint hierarchical fit
#: (SVI or NUTS) or per-tissue transfers summarised by moments.
POPULATION_METHODS = (*METHODS, "moments")


def _check_method(method: str, svi, nuts) -> None:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if not isinstance(svi, SVIConfig):
        raise TypeError(f"svi: expected a fitting.config.SVIConfig, got {type(svi).__name__}")
    if not isinstance(nuts, NUTSConfig):
        raise TypeError(f"nuts: expected a fitting.config.NUTSConfig, got "
                        f"{type(nuts).__name__}")


def transfer(
    source: FittedModel,
    new_calibration: Calibration,
    *,
    method: str = "svi",
    svi: SVIConfig = TRANSFER_SVI,
    nuts: NUTSConfig = TRANSFER_NUTS,
    population: dict[str, PopulationPrior] | None = None,
    min_sweeps: int = MIN_SWEEPS,
    shape_inflation: float = 1.0,
    site: SiteFit | str | None = "source",
    seed: int = 0,
    progress: bool | None = None,
    name: str = "",
    description: str = "",
) -> FittedModel:
    """Fit the tissue-level parameters of a new tissue; return its likelihood model.

    Per direction of the source: the shared shape's prior is the source posterior
    (:func:`shape_prior`), the tissue parameters' prior is ``population[direction]`` (or
    the one stored in the source, :func:`population_of`), and the posterior over both is
    found by SVI (``guide``: mean-field or full-covariance normal; optax Adam) or NUTS.
    The draws of
    ``apply_tissue(theta, phi)`` form the returned model, so ``models.predictive_table``
    integrates the remaining uncertainty (source shape and new-tissue parameters).

    The site effect (:mod:`models.site`): the new tissue's labelled sweeps of one line
    (a few-shot plan sweeps each condition along one line: ``Calibration.site``) share
    that line's error, so the fit integrates one site factor per line
    (:func:`models.site.grouped_log_lik`, with the source's sigma) instead of taking the
    lines' biases for the tissue's; and the returned model carries the source's site
    effect (``fit_info["site_effect"]``), which ``palpate`` applies to the repeated
    sweeps of a session. The marginal tables of the returned model already hold the
    between-site spread (the source was calibrated over many sites).

    Args:
        source: the source tissue's fitted model.
        new_calibration: labelled sweeps on the new tissue (known depth or no nodule);
            single sweeps per cell are fine (:func:`load_new_calibration`).
        method: "svi" or "nuts".
        svi: the SVI settings (:class:`fitting.config.SVIConfig`); default
            :data:`fitting.config.TRANSFER_SVI`: the full-covariance guide "mvn" (the
            tissue parameters trade off with each other on a few sweeps, offset against
            stiffness slope and depth contrast, and a mean-field guide under-states that
            spread; integrate it with ``predictive_table(..., n_draws)``), 4000 steps, the
            stop rule at ``tol`` 1e-3 nats per sweep or the loss's Monte Carlo noise.
        nuts: the NUTS settings (:class:`fitting.config.NUTSConfig`); default
            :data:`fitting.config.TRANSFER_NUTS`.
        population: population prior by direction (default: stored / default prior).
        min_sweeps: fewest sweeps accepted in all (>= :data:`MIN_SWEEPS` recommended).
        shape_inflation: factor on the source posterior's sd for the shared shape.
        site: "source" (default: the source model's own site effect,
            :func:`models.site.site_fit_of`; none if it has none), a ``models.SiteFit``,
            or None (every sweep independent, nothing carried).
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        name, description: provenance of the new model.

    Returns:
        A :class:`models.FittedModel` for the new tissue (method "transfer-svi" /
        "transfer-nuts"); ``meta["fit_info"]`` holds, per direction, the tissue
        parameters' posterior mean and sd ("transfer") and the population prior used.

    Raises:
        ValueError: see :func:`check_compatible`; an unknown ``method``.
    """
    _check_method(method, svi, nuts)
    population = check_populations(population)
    check_compatible(source, new_calibration, min_sweeps=min_sweeps)
    site_fit = _site_of(source, site)
    key = jax.random.PRNGKey(seed)
    fits, info, pops = {}, {}, {}
    for i, (direction, fit) in enumerate(source.fits.items()):
        pops[direction] = population.get(direction) or population_of(source, direction)
        fits[direction], info[direction] = _transfer_direction(
            fit, new_calibration, direction, pops[direction], method=method, svi=svi,
            nuts=nuts, key=jax.random.fold_in(key, i), shape_inflation=shape_inflation,
            site=site_fit, progress=interactive(progress),
        )
        info[direction]["site_lines"] = _lines(new_calibration, direction, site_fit)
    meta = _transfer_meta(source, new_calibration, info, pops, method, name, description)
    out = FittedModel(fits, f"transfer-{method}", source.grid, meta)
    src = source.meta.get("name", "") or "(unnamed)"
    if site_fit is not None and site_fit.direction in fits:
        site_fit = dataclasses.replace(site_fit, curve_var=curve_variance(out, site_fit))
    out = with_site_fit(out, site_fit, f"carried from the source model {src} by transfer, "
                        "with the moved curve's posterior variance (curve_var)")
    out = with_width_fit(out, _width_of(source, new_calibration, site_fit, seed, out),
                         f"moved from the source model {src} by transfer, anchored on the "
                         "moved curve")
    return with_position_fit(out, position_fit_of(source, "source"),
                             f"carried from the source model {src} by transfer")


def _width_of(source: FittedModel, cal: Calibration, site: SiteFit | None, seed: int,
              moved: FittedModel):
    """The source's peak-width term moved by the new sweeps' widths
    (:func:`fitting.width.transfer_width`), anchored on the moved model's curve at site
    node 0 (``log_f_reference`` of ``moved`` with ``site``) and following its move from the
    source's curve (with the source's own site effect), where the source has one, the
    transfer carries its site effect and the sweeps have widths; else None."""
    from ..width import log_f_reference, transfer_width

    src = width_fit_of(source, "source")
    if src is None or site is None:
        return None

    def sigma(d):
        return site.sigma_on(d)[:-1]

    def ref(d, k):
        return log_f_reference(moved, site, d, k)

    def omega(d, k):
        return site.omega_on(d, k)[:, :-1]

    # the curve the source's term was anchored on: the source's, with its own site effect
    src_site = site_fit_of(source, "source")

    def src_ref(d, k):
        return log_f_reference(source, src_site, d, k)

    return transfer_width(src, cal, sigma, log_f_ref=ref,
                          source_log_f_ref=None if src_site is None else src_ref,
                          f_within_sd=omega, seed=seed)


def _site_of(source: FittedModel, site) -> SiteFit | None:
    """The site effect a transfer uses (``transfer``'s ``site``)."""
    if isinstance(site, str):
        if site != "source":
            raise ValueError(f"site: expected 'source', a models.SiteFit or None, got "
                             f"{site!r}")
        return site_fit_of(source, "source")
    if site is not None and not isinstance(site, SiteFit):
        raise ValueError(f"site: expected 'source', a models.SiteFit or None, got "
                         f"{type(site).__name__}")
    return site


def _lines(cal: Calibration, direction: str, site: SiteFit | None) -> int:
    """How many sweep lines share a site factor in the fit of ``direction`` (0: none)."""
    if site is None or site.direction != direction:
        return 0
    sub = cal.where_direction(direction)
    g = sub.site_groups()
    return int(np.sum(np.bincount(g) > 1)) if g.size else 0


def _transfer_direction(fit: DirectionFit, cal: Calibration, direction: str,
                        pop: PopulationPrior, **kw) -> tuple[DirectionFit, dict]:
    """One direction of :func:`transfer`: the fit, and the moved shape as a DirectionFit."""
    check_spec(fit.spec)
    out, fi = fit_tissues(fit, [cal], direction, pop.loc, pop.scale, learn=False,
                          df=pop.df, label=direction, **kw)
    theta, phi = out["theta"], out["phi"][..., 0, :]
    moved = np.asarray(apply_tissue_theta(theta, phi, fit.spec), np.float64)
    flat = phi.reshape(-1, N_TISSUE)
    info = fi | {"phi_mean": flat.mean(0).tolist(), "phi_sd": flat.std(0).tolist()}
    return DirectionFit(fit.spec, unpack(moved, fit.spec), cell_counts(cal, direction)), info


def _transfer_meta(source: FittedModel, cal: Calibration, info: dict, pops: dict,
                   method: str, name: str, description: str) -> dict:
    """The transferred model's provenance: its sweeps, the source, the population used."""
    src_meta = {"name": source.meta.get("name", ""), "method": source.method,
                "tissue": source.meta.get("tissue", ""), "source": source.meta.get("source", "")}
    # the protocol the curves belong to: the transfer moves them, it does not change where
    # a longitudinal sweep finds its zero (palpate reads it: jaxpalp.cli.tables.model_zero)
    zero = (source.meta.get("fit_info") or {}).get("longitudinal_zero")
    return provenance(
        cal, name=name, description=description or (
            f"transferred from {src_meta['name'] or 'a source model'} with "
            f"{len(cal)} labelled sweeps ({method})"),
        fit_info={"transfer": info, "transferred_from": src_meta,
                  "population": {d: p.to_dict() for d, p in pops.items()},
                  **({} if zero is None else {"longitudinal_zero": zero})},
    )


def learn_population(
    source: FittedModel,
    calibrations: Sequence[Calibration],
    *,
    hyper: PopulationPrior | None = None,
    method: str = "svi",
    df: float | str | None = None,
    svi: SVIConfig = POPULATION_SVI,
    nuts: NUTSConfig = TRANSFER_NUTS,
    seed: int = 0,
    progress: bool | None = None,
) -> dict[str, PopulationPrior]:
    """Learn the population prior of the tissue-level parameters from source tissues.

    ``method`` "svi" / "nuts": the hierarchical model with T = ``len(calibrations)``
    tissues sharing the source's shape; (mu, tau) get hyperpriors centred on ``hyper``
    (default: the default population). The prior of a *new* tissue is the posterior
    predictive of phi: mean E[mu], sd sqrt(E[tau^2] + Var[mu]) (per parameter).

    ``method`` "moments" (empirical Bayes by moments): each tissue is transferred on its
    own under ``hyper`` (:func:`transfer`, full-covariance SVI), and the population is
    the mean of the T posterior means and their spread, sd = sqrt(s^2 (1 + 1/T) +
    mean posterior variance) with s the sd over tissues (ddof 1): a new tissue's
    predictive under a normal population with the mean estimated from T tissues. Unlike
    the joint fit it cannot shrink tau to zero on a parameter the tissues barely inform
    (a mean-field guide on the scale of a funnel tends to).

    Args:
        source: the model whose shape is shared (fitted on one of the tissues, or on
            their pool).
        calibrations: one calibration per source tissue (>= 2 to learn a spread).
        hyper: centre and scale of the hyperpriors ("svi" / "nuts") or the prior of each
            tissue's own transfer ("moments"); default :func:`default_population`.
        method: "svi", "nuts" (the joint fit) or "moments" (:data:`POPULATION_METHODS`).
        df: the returned population's tails: None (normal), a number (Student-t degrees
            of freedom), or "auto": T - 1, the predictive of one more tissue when the
            spread itself is estimated from T tissues.
        svi: the SVI settings (:class:`fitting.config.SVIConfig`); default
            :data:`fitting.config.POPULATION_SVI` (mean field). "moments" transfers each
            tissue with these settings but the full-covariance guide.
        nuts: the NUTS settings of "nuts" (:class:`fitting.config.NUTSConfig`).

    Returns:
        Population prior by direction; store it with :func:`with_population`.
    """
    if method not in POPULATION_METHODS:
        raise ValueError(f"method: expected one of {POPULATION_METHODS}, got {method!r}")
    _check_method("svi", svi, nuts)
    if len(calibrations) < 2:
        raise ValueError(
            f"calibrations: expected at least 2 source tissues to learn a population "
            f"spread, got {len(calibrations)} (one tissue: use default_population())"
        )
    for c in calibrations:
        check_compatible(source, c)
    site_fit = site_fit_of(source, "source")
    hyper = hyper or default_population()
    if isinstance(df, str):
        if df != "auto":
            raise ValueError(f"df: expected None, a number > 0 or 'auto', got {df!r}")
        df = float(len(calibrations) - 1)
    if method == "moments":
        pops = _population_by_moments(source, calibrations, hyper,
                                      svi=svi.replace(guide=TRANSFER_SVI.guide), seed=seed,
                                      progress=progress)
        return {d: dataclasses.replace(p, df=df) for d, p in pops.items()}
    key = jax.random.PRNGKey(seed)
    return {
        direction: _joint_population(
            fit, calibrations, direction, hyper, df, method=method,
            key=jax.random.fold_in(key, i), svi=svi, nuts=nuts, site=site_fit,
            progress=interactive(progress),
        )
        for i, (direction, fit) in enumerate(source.fits.items())
    }


def _joint_population(fit: DirectionFit, calibrations: Sequence[Calibration], direction: str,
                      hyper: PopulationPrior, df: float | None, **kw) -> PopulationPrior:
    """One direction of :func:`learn_population` by the joint fit: the posterior predictive
    of a new tissue's phi, mean E[mu] and sd sqrt(E[tau^2] + Var[mu])."""
    out, _ = fit_tissues(fit, calibrations, direction, hyper.loc, hyper.scale, learn=True,
                         label=f"population {direction}", **kw)
    mu = out["pop_loc"].reshape(-1, N_TISSUE)
    tau = out["pop_scale"].reshape(-1, N_TISSUE)
    scale = np.sqrt(np.mean(tau**2, axis=0) + np.var(mu, axis=0))
    return PopulationPrior(tuple(mu.mean(0)), tuple(np.maximum(scale, 1e-3)),
                           len(calibrations), df)


def _population_by_moments(source, calibrations, hyper, *, seed, **kw):
    """:func:`learn_population` with ``method="moments"`` (its docstring)."""
    hypers = {d: hyper for d in source.fits}
    means, variances = {d: [] for d in source.fits}, {d: [] for d in source.fits}
    for t, cal in enumerate(calibrations):
        m = transfer(source, cal, population=hypers, seed=seed + t, **kw)
        for d, info in m.meta["fit_info"]["transfer"].items():
            means[d].append(info["phi_mean"])
            variances[d].append(np.square(info["phi_sd"]))
    n_t = len(calibrations)
    out = {}
    for d in source.fits:
        mu = np.asarray(means[d], np.float64)
        var = np.var(mu, axis=0, ddof=1) * (1.0 + 1.0 / n_t) + np.mean(variances[d], axis=0)
        out[d] = PopulationPrior(tuple(mu.mean(0)), tuple(np.maximum(np.sqrt(var), 1e-3)),
                                 n_t)
    return out


