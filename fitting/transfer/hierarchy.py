"""The hierarchical fit of one direction on the one inference runner (:mod:`fitting.inference`).

Builds what :func:`models.hierarchical.hierarchical_model` needs from a source fit and the
tissues' calibrations (the shared shape's prior, the rows padded to a few fixed sizes, the
data-free starting values) and runs SVI or NUTS on it. :func:`fitting.transfer.transfer`
(one new tissue, population fixed) and :func:`fitting.transfer.learn_population` (T
tissues, population learnt) are its two uses.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from models.calibration import Calibration
from models.fitted import DirectionFit
from models.hierarchical import N_TISSUE, hierarchical_model
from models.mixture import Design, MixtureSpec, design, pack
from models.site import SiteFit, row_sigma

from .._prepare import structure_of
from ..config import NUTSConfig, SVIConfig
from ..inference import SVIProgram, nuts_sampler, run_nuts, run_svi, svi_program

__all__ = ["PAD_SIZES", "SHAPE_SD_FLOOR", "fit_tissues", "shape_prior"]

#: Floor on the sd of the shared shape's prior (unit scale): a MAP source fit has none.
SHAPE_SD_FLOOR = 1e-3
#: Rows are zero-padded (weight 0) to the next of these sizes, so that one compiled
#: program serves calibrations of many sizes; beyond the last, to a multiple of it.
PAD_SIZES = (16, 64, 256, 1024, 4096)
#: The sites a fit returns: the shared shape, the tissues' parameters, the population.
SITES = ("theta", "phi", "pop_loc", "pop_scale")


def shape_prior(fit: DirectionFit, inflation: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sd of the source's packed ``theta`` draws: the shared shape's prior."""
    theta = pack({k: np.asarray(v, np.float64) for k, v in fit.flat_draws().items()}, fit.spec)
    sd = np.maximum(theta.std(axis=0) * float(inflation), SHAPE_SD_FLOOR)
    return theta.mean(axis=0), sd




class _Rows(NamedTuple):
    x: Design
    tissue: jax.Array
    weight: jax.Array
    f: jax.Array
    n: int
    group: jax.Array | None = None  # each row's sweep line (models.site.grouped_log_lik)
    sigma: jax.Array | None = None  # sd of its log site factor


def _pad_size(n: int) -> int:
    for s in PAD_SIZES:
        if n <= s:
            return s
    top = PAD_SIZES[-1]
    return -(-n // top) * top

def _rows(cals: Sequence[Calibration], direction: str, spec: MixtureSpec,
          site: SiteFit | None = None) -> _Rows:
    """Every tissue's rows of ``direction``, tissue index and weight 1, then padding rows
    of weight 0 up to :func:`_pad_size` (no nodule, the first stiffness, the median F).

    With a site effect ``site`` of this direction, also each row's sweep line (lines of
    different tissues apart; padding rows each their own) and its factor's sd
    (:func:`models.site.row_sigma`)."""
    subs = [c.where_direction(direction) for c in cals]
    d = np.concatenate([s.depth_mm for s in subs])
    k = np.concatenate([s.stiffness_nm_per_rad for s in subs])
    f = np.concatenate([s.prominence_n for s in subs])
    t = np.concatenate([np.full(len(s), i) for i, s in enumerate(subs)])
    n = f.size
    pad = _pad_size(n) - n
    d = np.concatenate([d, np.full(pad, np.nan)])
    k = np.concatenate([k, np.full(pad, k[0])])
    fill = float(np.median(f))  # in every family's support; its weight is 0
    f = np.concatenate([f, np.full(pad, fill)])
    t = np.concatenate([t, np.zeros(pad, int)])
    w = np.concatenate([np.ones(n), np.zeros(pad)])
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    rows = _Rows(x, jnp.asarray(t), jnp.asarray(w), jnp.asarray(f), n)
    if site is None or site.direction != direction:
        return rows
    groups, offset = [], 0
    for sub in subs:
        g = sub.site_groups()
        groups.append(g + offset)
        offset += int(g.max(initial=-1)) + 1
    g = np.concatenate([*groups, offset + np.arange(pad)])
    sig = np.concatenate([row_sigma(site, sub.direction, sub.depth_mm) for sub in subs]
                         + [np.zeros(pad)])
    return rows._replace(group=jnp.asarray(g), sigma=jnp.asarray(sig, rows.f.dtype))


def _model(structure: MixtureSpec, n_tissues: int, learn: bool, df: float | None,
           grouped: bool = False):
    def model(x, tissue, weight, f, shape_loc, shape_scale, pop_loc, pop_scale,
              group=None, sigma=None):
        hierarchical_model(
            x, tissue, weight, f, spec=structure, n_tissues=n_tissues, shape_loc=shape_loc,
            shape_scale=shape_scale, pop_loc=pop_loc, pop_scale=pop_scale,
            learn_population=learn, pop_df=df, site_group=group, site_sigma=sigma,
        )

    return model


def _init_values(n_theta: int, n_tissues: int, learn: bool) -> dict:
    """Data-free starting values: the source shape, every tissue at the population mean."""
    v = {"shape_z": jnp.zeros(n_theta), "z": jnp.zeros((n_tissues, N_TISSUE))}
    if learn:
        v |= {"pop_z": jnp.zeros(N_TISSUE), "pop_h": jnp.ones(N_TISSUE)}
    return v


@functools.lru_cache(maxsize=16)
def _svi_program(structure: MixtureSpec, n_theta: int, n_tissues: int, learn: bool,
                 df: float | None, guide: str, optimizer, chunk: int,
                 grouped: bool = False) -> SVIProgram:
    """The SVI program of one model structure (data-free key: the rows enter as data)."""
    return svi_program(
        _model(structure, n_tissues, learn, df, grouped), guide=guide,
        init_values=_init_values(n_theta, n_tissues, learn), optimizer=optimizer,
        chunk=chunk, sites=SITES,
    )


@functools.lru_cache(maxsize=8)
def _nuts_sampler(structure: MixtureSpec, n_theta: int, n_tissues: int, learn: bool,
                  df: float | None, nuts: NUTSConfig, progress: bool, grouped: bool = False):
    """The NUTS sampler of one model structure (the rows enter as data)."""
    return nuts_sampler(
        _model(structure, n_tissues, learn, df, grouped), nuts,
        init_values=_init_values(n_theta, n_tissues, learn), progress=progress,
    )


def fit_tissues(
    fit: DirectionFit,
    calibrations: Sequence[Calibration],
    direction: str,
    pop_loc,
    pop_scale,
    *,
    learn: bool,
    method: str,
    key: jax.Array,
    svi: SVIConfig,
    nuts: NUTSConfig,
    df: float | None = None,
    shape_inflation: float = 1.0,
    site: SiteFit | None = None,
    progress: bool = False,
    label: str = "",
) -> tuple[dict[str, np.ndarray], dict]:
    """The hierarchical model of ``direction`` on T = ``len(calibrations)`` tissues, by SVI
    or NUTS.

    Args:
        fit: the source's fit of the direction (its shape's prior, :func:`shape_prior`).
        calibrations: one calibration per tissue.
        direction: "lateral" or "longitudinal".
        pop_loc, pop_scale: the population prior (fixed), or the centre and scale of the
            hyperpriors on it with ``learn``; shape (7,).
        learn: learn the population mean and sd (several tissues).
        method: "svi" or "nuts".
        key: PRNG key.
        svi: the SVI settings (:class:`fitting.config.SVIConfig`).
        nuts: the NUTS settings (:class:`fitting.config.NUTSConfig`).
        df: Student-t degrees of freedom of the tissue latents (None: normal).
        shape_inflation: factor on the source posterior's sd for the shared shape.
        site: the source's site effect (``models.SiteFit``): rows swept along one line
            share a site factor, integrated out (:func:`models.site.grouped_log_lik`);
            None: every row independent.
        progress: progress bars.
        label: names the fit in bars and errors.

    Returns:
        (draws, info): :data:`SITES` present in the model, float64 arrays (chain, draw,
        ...) (one chain for SVI); info with ``method``, ``n_obs`` (rows, padding
        excluded) and the runner's report.
    """
    loc, sd = shape_prior(fit, shape_inflation)
    rows = _rows(calibrations, direction, fit.spec, site)
    args = (rows.x, rows.tissue, rows.weight, rows.f, jnp.asarray(loc), jnp.asarray(sd),
            jnp.asarray(pop_loc), jnp.asarray(pop_scale))
    grouped = rows.group is not None
    if grouped:
        args = (*args, rows.group, rows.sigma)
    structure, n_t = structure_of(fit.spec), len(calibrations)
    if method == "svi":
        program = _svi_program(structure, loc.size, n_t, learn, df, svi.guide, svi.opt(),
                               svi.chunk, grouped)
        draws, info = run_svi(program, args, key, svi, n_obs=rows.n, progress=progress,
                              label=f"transfer SVI {label}")
        return {k: v[None] for k, v in draws.items()}, {"method": "svi", **info}
    mcmc = _nuts_sampler(structure, loc.size, n_t, learn, df, nuts, bool(progress), grouped)
    res = run_nuts(mcmc, args, key, sites=SITES)
    return res.draws, {"method": "nuts", **res.info, "n_obs": rows.n}
