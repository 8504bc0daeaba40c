"""Transfer a fitted likelihood model to a new tissue from a few labelled sweeps.

The paper's likelihoods hold for one tissue thickness, nodule size and sweep speed
(Discussion). :func:`transfer` keeps the source model's shape over (depth, stiffness) and
re-learns the tissue-level parameters of :mod:`models.hierarchical` (prominence offset,
depth contrast, stiffness response, noise scale; per direction) from as few as
:data:`MIN_SWEEPS` labelled sweeps on the new tissue (known depth, or known to have no
nodule), by SVI or NUTS. The posterior draws of the moved shape are an ordinary
:class:`models.FittedModel`, so ``models.predictive_table`` carries the remaining
uncertainty into the controller's tables.

:func:`learn_population` learns the population prior of the tissue-level parameters from
several source tissues' calibrations (the hierarchical model with T tissues, or per-tissue
transfers summarised by moments; optionally Student-t tails); without it the prior is
:func:`models.hierarchical.default_population`. :func:`save_population` /
:func:`load_population` keep one in a JSON file (``jaxpalp transfer --population``).
benchmarks/eval_transfer.py learns it from simulated source phantoms that are none of
its targets and uses it for every target.

Evaluation helpers (closed loop, resampling held-out simulated prominences):
:func:`split_trials`, :func:`few_shot`, :func:`controller_grid`, :func:`closed_loop`
(on ``jaxpalp.evaluation``'s batched episodes).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import xarray as xr
from numpyro.infer import MCMC, NUTS, SVI, Predictive, Trace_ELBO, init_to_value
from numpyro.infer.autoguide import AutoMultivariateNormal, AutoNormal

from jaxpalp.controller import Controller, Thresholds
from jaxpalp.grid import Grid
from jaxpalp.io import check_schema
from models.calibration import DIRECTIONS, Calibration, validate
from models.fitted import DirectionFit, FittedModel
from models.hierarchical import (
    N_TISSUE,
    PopulationPrior,
    apply_tissue_theta,
    check_spec,
    default_population,
    hierarchical_model,
)
from models.mixture import Design, MixtureSpec, design, pack, unpack
from models.table import predictive_table

from ._prepare import cell_counts, interactive, provenance
from .data import load_calibration

METHODS = ("svi", "nuts")
#: How :func:`learn_population` learns a population prior: the joint hierarchical fit
#: (SVI or NUTS) or per-tissue transfers summarised by moments.
POPULATION_METHODS = (*METHODS, "moments")
#: SVI guides: a full-covariance normal over every latent (the default: the tissue
#: parameters trade off with each other on a few sweeps, offset against stiffness slope
#: and depth contrast, and a mean-field guide under-states that spread), or mean-field.
#: Integrate the wider posterior with enough draws (``predictive_table(..., n_draws)``;
#: :data:`PREDICTIVE_DRAWS`).
GUIDES = {"normal": AutoNormal, "mvn": AutoMultivariateNormal}
#: Posterior draws the evaluation's predictive tables integrate for a transferred model
#: (8 draws represent a few-shot posterior coarsely: 32 lowered the closed-loop depth RMSE
#: by 3-7 % on four simulated targets).
PREDICTIVE_DRAWS = 32
#: Fewest labelled sweeps a transfer accepts, in all and per fitted direction.
MIN_SWEEPS = 5
MIN_SWEEPS_PER_DIRECTION = 2
#: Floor on the sd of the shared shape's prior (unit scale): a MAP source fit has none.
SHAPE_SD_FLOOR = 1e-3
#: Rows are zero-padded (weight 0) to the next of these sizes, so that one compiled
#: program serves calibrations of many sizes; beyond the last, to a multiple of it.
PAD_SIZES = (16, 64, 256, 1024, 4096)


# -- inputs ------------------------------------------------------------------------------


def load_new_calibration(path: str | os.PathLike) -> Calibration:
    """A few-shot calibration from a tidy CSV or a campaign ``.nc`` file.

    ``fitting.data.load_calibration`` with ``min_trials=1``: a transfer takes single
    labelled sweeps (it estimates no per-cell density). Same columns / schema and checks.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the column, line or schema field that is wrong.
    """
    return load_calibration(path, min_trials=1)


def check_compatible(source: FittedModel, cal: Calibration, *, min_sweeps: int = MIN_SWEEPS):
    """Refuse a calibration the source model cannot be transferred with.

    Raises:
        TypeError: if the inputs are not a ``FittedModel`` and a ``Calibration``.
        ValueError: naming the field: a direction the source has no fit for, too few
            sweeps in all or in a direction, a stiffness outside the source's calibrated
            levels, a depth outside its depth range, F = 0 N under a log-normal family.
    """
    if not isinstance(source, FittedModel):
        raise TypeError(f"source: expected a models.FittedModel, got {type(source).__name__}")
    if not isinstance(cal, Calibration):
        raise TypeError(
            f"new_calibration: expected a models.Calibration, got {type(cal).__name__}"
        )
    if len(cal) < int(min_sweeps):
        raise ValueError(
            f"new_calibration: expected at least {min_sweeps} labelled sweeps, got {len(cal)}"
        )
    for d in np.unique(cal.direction):
        if d not in source.fits:
            raise ValueError(
                f"new_calibration.direction: the source model has fits for "
                f"{tuple(source.fits)}, got sweeps in {d!r}"
            )
    for d, fit in source.fits.items():
        sub = cal.where_direction(d)
        if len(sub) < MIN_SWEEPS_PER_DIRECTION:
            raise ValueError(
                f"new_calibration.direction: expected at least {MIN_SWEEPS_PER_DIRECTION} "
                f"labelled {d} sweeps (the source fits {d}), got {len(sub)}"
            )
        klo, khi = _calibrated_stiffness_range(fit)
        k = sub.stiffness_nm_per_rad
        bad = (k < klo - 1e-6) | (k > khi + 1e-6)
        if np.any(bad):
            raise ValueError(
                f"new_calibration.stiffness_nm_per_rad: expected {d} stiffnesses within the "
                f"source's calibrated range [{klo:g}, {khi:g}] Nm/rad, got {k[bad][0]:g}"
            )
        dlo, dhi = fit.spec.depth_range_mm
        dd = sub.depth_mm[sub.nodule]
        bad = (dd < dlo - 1e-6) | (dd > dhi + 1e-6)
        if np.any(bad):
            raise ValueError(
                f"new_calibration.depth_mm: expected {d} depths within the source's depth "
                f"range [{dlo:g}, {dhi:g}] mm (no extrapolation), got {dd[bad][0]:g}"
            )
        if fit.spec.family == "lognormal" and np.any(sub.prominence_n <= 0):
            raise ValueError(
                f"new_calibration.prominence_n: the source's {d} family is log-normal and "
                f"needs F > 0 N; {int(np.sum(sub.prominence_n <= 0))} rows are 0 N"
            )


def _calibrated_stiffness_range(fit: DirectionFit) -> tuple[float, float]:
    """The span of stiffness levels the source saw (its ``n_obs``), else its spec's range."""
    if fit.n_obs is not None and "stiffness" in fit.n_obs.coords:
        ks = np.asarray(fit.n_obs["stiffness"].values, float)
        counts = np.asarray(fit.n_obs.values).sum(axis=0)
        ks = ks[counts > 0] if np.any(counts > 0) else ks
        return float(ks.min()), float(ks.max())
    return tuple(float(v) for v in fit.spec.stiffness_range_nm_per_rad)


# -- population prior stored with a model -----------------------------------------------


def population_of(model: FittedModel, direction: str) -> PopulationPrior:
    """The population prior stored in ``model.meta["fit_info"]["population"]``, else the
    default (one source tissue)."""
    pops = (model.meta.get("fit_info") or {}).get("population") or {}
    if direction in pops:
        return PopulationPrior.from_dict(pops[direction])
    return default_population()


def with_population(model: FittedModel, populations: dict[str, PopulationPrior]):
    """A copy of ``model`` that carries ``populations`` (saved with it in the netCDF)."""
    meta = dict(model.meta)
    info = dict(meta.get("fit_info") or {})
    info["population"] = {d: p.to_dict() for d, p in populations.items()}
    meta["fit_info"] = info
    return dataclasses.replace(model, meta=meta)


def check_populations(populations) -> dict[str, PopulationPrior]:
    """Validate a population prior by direction (``None``: an empty dict).

    Raises:
        TypeError: not a dict of :class:`models.hierarchical.PopulationPrior`.
        ValueError: a direction outside ``models.calibration.DIRECTIONS``.
    """
    if populations is None:
        return {}
    if not isinstance(populations, dict):
        raise TypeError(
            f"population: expected a dict of PopulationPrior by direction, got "
            f"{type(populations).__name__}"
        )
    for d, p in populations.items():
        if d not in DIRECTIONS:
            raise ValueError(f"population: expected directions in {DIRECTIONS}, got {d!r}")
        if not isinstance(p, PopulationPrior):
            raise TypeError(
                f"population[{d!r}]: expected a PopulationPrior, got {type(p).__name__}"
            )
    return dict(populations)


#: Schema of a population file (:func:`save_population`).
POPULATION_SCHEMA, POPULATION_SCHEMA_VERSION = "jaxpalp.population", 1


def save_population(populations: dict[str, PopulationPrior], path: str | os.PathLike):
    """Write a population prior by direction as JSON (``jaxpalp transfer --population``):
    ``{"schema": "jaxpalp.population", "schema_version": 1, "populations": {direction:
    {names, loc, scale, n_tissues, df}}}``."""
    pops = check_populations(populations)
    doc = {"schema": POPULATION_SCHEMA, "schema_version": POPULATION_SCHEMA_VERSION,
           "populations": {d: p.to_dict() for d, p in pops.items()}}
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=1)


def load_population(path: str | os.PathLike) -> dict[str, PopulationPrior]:
    """Read a population prior written by :func:`save_population`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, another schema or version, not an object by direction, or a
            wrong field (named).
    """
    where = f"population file {os.fspath(path)!r}"
    try:
        with open(path) as fh:
            raw = json.load(fh)
    except json.JSONDecodeError as e:
        raise ValueError(f"{where}: not JSON ({e})") from e
    check_schema(raw, POPULATION_SCHEMA, POPULATION_SCHEMA_VERSION, where)
    pops = raw.get("populations")
    if not isinstance(pops, dict) or not pops:
        raise ValueError(f"{where}: populations: expected an object by direction "
                         f"{DIRECTIONS}, got {type(pops).__name__}")
    out = {}
    for d, v in pops.items():
        if not isinstance(v, dict):
            raise ValueError(f"population.{d}: expected an object, got {type(v).__name__}")
        out[d] = PopulationPrior.from_dict(v)
    return check_populations(out)


def shape_prior(fit: DirectionFit, inflation: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sd of the source's packed ``theta`` draws: the shared shape's prior."""
    theta = pack({k: np.asarray(v, np.float64) for k, v in fit.flat_draws().items()}, fit.spec)
    sd = np.maximum(theta.std(axis=0) * float(inflation), SHAPE_SD_FLOOR)
    return theta.mean(axis=0), sd


# -- fitting ----------------------------------------------------------------------------


class _Rows(NamedTuple):
    x: Design
    tissue: jax.Array
    weight: jax.Array
    f: jax.Array
    n: int


def _pad_size(n: int) -> int:
    for s in PAD_SIZES:
        if n <= s:
            return s
    top = PAD_SIZES[-1]
    return -(-n // top) * top


def _rows(cals: Sequence[Calibration], direction: str, spec: MixtureSpec) -> _Rows:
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
    return _Rows(x, jnp.asarray(t), jnp.asarray(w), jnp.asarray(f), n)


def _structure(spec: MixtureSpec) -> MixtureSpec:
    return dataclasses.replace(spec, center=0.0, spread=1.0, nn_center=0.0, nn_spread=1.0)


def _model(structure: MixtureSpec, n_tissues: int, learn: bool, df: float | None = None):
    def model(x, tissue, weight, f, shape_loc, shape_scale, pop_loc, pop_scale):
        hierarchical_model(
            x, tissue, weight, f, spec=structure, n_tissues=n_tissues, shape_loc=shape_loc,
            shape_scale=shape_scale, pop_loc=pop_loc, pop_scale=pop_scale,
            learn_population=learn, pop_df=df,
        )

    return model


def _init_values(structure: MixtureSpec, n_theta: int, n_tissues: int, learn: bool) -> dict:
    v = {"shape_z": jnp.zeros(n_theta), "z": jnp.zeros((n_tissues, N_TISSUE))}
    if learn:
        v |= {"pop_z": jnp.zeros(N_TISSUE), "pop_h": jnp.ones(N_TISSUE)}
    return v


@functools.lru_cache(maxsize=16)
def _svi_runner(structure: MixtureSpec, n_theta: int, n_tissues: int, learn: bool,
                learning_rate: float, chunk: int, num_draws: int, shapes: tuple,
                guide_name: str = "normal", df: float | None = None):
    """Jitted SVI init / chunk / draw functions for one model structure (data-free key).

    Keyed on the data's array shapes too: the autoguide keeps the prototype trace of its
    first (jitted) initialisation, so each runner may only ever be traced for one set of
    shapes (rows are padded to :data:`PAD_SIZES` to keep those few).
    """
    model = _model(structure, n_tissues, learn, df)
    guide = GUIDES[guide_name](model, init_loc_fn=init_to_value(
        values=_init_values(structure, n_theta, n_tissues, learn)), init_scale=0.1)
    opt = optax.chain(optax.clip_by_global_norm(10.0), optax.adam(learning_rate))
    svi = SVI(model, guide, opt, Trace_ELBO())

    @jax.jit
    def run_chunk(state, *args):
        return jax.lax.scan(lambda s, _: svi.update(s, *args), state, None, length=chunk)

    @jax.jit
    def draw(key, params, *args):
        pred = Predictive(model, guide=guide, params=params, num_samples=num_draws,
                          return_sites=["theta", "phi", "pop_loc", "pop_scale"])
        return pred(key, *args)

    return jax.jit(svi.init), run_chunk, draw, svi


def _fit(structure, args, n_obs_rows, *, n_tissues, learn, method, key, steps, lr, chunk,
         tol, num_draws, num_warmup, num_samples, num_chains, progress, label,
         guide="normal", df=None):
    n_theta = int(args[4].shape[0])
    if method == "svi":
        init, run_chunk, draw, svi = _svi_runner(
            structure, n_theta, n_tissues, learn, float(lr), int(chunk), int(num_draws),
            tuple(tuple(a.shape) for a in jax.tree.leaves(args)), guide, df)
        k_init, k_draw = jax.random.split(key)
        state = init(k_init, *args)
        means, done, converged = [], 0, False
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=steps, desc=f"transfer SVI {label}", leave=False)
        while done < steps:
            state, losses = run_chunk(state, *args)
            done += chunk
            m = float(np.mean(np.asarray(losses)))
            if not np.isfinite(m):
                raise FloatingPointError(
                    f"transfer SVI {label}: the loss became {m} after {done} steps; lower "
                    f"learning_rate"
                )
            means.append(m)
            if bar is not None:
                bar.update(chunk)
            if len(means) >= 2 and abs(means[-1] - means[-2]) / n_obs_rows < tol:
                converged = True
                break
        if bar is not None:
            bar.close()
        out = draw(k_draw, svi.get_params(state), *args)
        out = {k: np.asarray(v, np.float64)[None] for k, v in out.items()}
        info = {"method": "svi", "guide": guide, "steps": done, "converged": converged,
                "loss_per_obs_by_chunk": [float(v / n_obs_rows) for v in means]}
        return out, info
    model = _model(structure, n_tissues, learn, df)
    kernel = NUTS(model, init_strategy=init_to_value(
        values=_init_values(structure, n_theta, n_tissues, learn)), target_accept_prob=0.9)
    mcmc = MCMC(kernel, num_warmup=int(num_warmup), num_samples=int(num_samples),
                num_chains=int(num_chains), chain_method="sequential", progress_bar=progress)
    mcmc.run(key, *args, extra_fields=("diverging",))
    out = mcmc.get_samples(group_by_chain=True)
    keep = ("theta", "phi", "pop_loc", "pop_scale")
    out = {k: np.asarray(v, np.float64) for k, v in out.items() if k in keep}
    div = int(np.asarray(mcmc.get_extra_fields()["diverging"]).sum())
    info = {"method": "nuts", "num_warmup": int(num_warmup), "num_samples": int(num_samples),
            "num_chains": int(num_chains), "divergences": div}
    return out, info


def _check_method(method: str, guide: str = "normal") -> None:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if guide not in GUIDES:
        raise ValueError(f"guide: expected one of {tuple(GUIDES)}, got {guide!r}")


def transfer(
    source: FittedModel,
    new_calibration: Calibration,
    *,
    method: str = "svi",
    guide: str = "mvn",
    population: dict[str, PopulationPrior] | None = None,
    min_sweeps: int = MIN_SWEEPS,
    shape_inflation: float = 1.0,
    max_steps: int = 4000,
    chunk: int = 250,
    tol: float = 1e-3,
    learning_rate: float = 0.02,
    num_draws: int = 400,
    num_warmup: int = 500,
    num_samples: int = 500,
    num_chains: int = 1,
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

    Args:
        source: the source tissue's fitted model.
        new_calibration: labelled sweeps on the new tissue (known depth or no nodule);
            single sweeps per cell are fine (:func:`load_new_calibration`).
        method: "svi" or "nuts".
        guide: SVI guide, "mvn" (full covariance, the default) or "normal" (mean-field)
            (:data:`GUIDES`). On 25 sweeps of simulated targets the full covariance,
            with 32-draw predictive tables, gave a lower closed-loop depth RMSE than the
            mean field on 3 of 4 targets and a smaller spread between few-shot draws
            (benchmarks/eval_transfer.py).
        population: population prior by direction (default: stored / default prior).
        min_sweeps: fewest sweeps accepted in all (>= :data:`MIN_SWEEPS` recommended).
        shape_inflation: factor on the source posterior's sd for the shared shape.
        max_steps, chunk, tol, learning_rate: SVI budget, chunk length, convergence
            (change of the chunk-mean loss below ``tol`` nats per sweep), Adam step.
        num_draws: SVI draws kept.
        num_warmup, num_samples, num_chains: NUTS settings.
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        name, description: provenance of the new model.

    Returns:
        A :class:`models.FittedModel` for the new tissue (method "transfer-svi" /
        "transfer-nuts"); ``meta["fit_info"]`` holds, per direction, the tissue
        parameters' posterior mean and sd ("transfer") and the population prior used.

    Raises:
        ValueError: see :func:`check_compatible`; an unknown ``method`` or ``guide``.
    """
    _check_method(method, guide)
    population = check_populations(population)
    check_compatible(source, new_calibration, min_sweeps=min_sweeps)
    key = jax.random.PRNGKey(seed)
    fits, info, pops = {}, {}, {}
    for i, (direction, fit) in enumerate(source.fits.items()):
        check_spec(fit.spec)
        pop = population.get(direction) or population_of(source, direction)
        pops[direction] = pop
        loc, sd = shape_prior(fit, shape_inflation)
        rows = _rows([new_calibration], direction, fit.spec)
        args = (rows.x, rows.tissue, rows.weight, rows.f, jnp.asarray(loc), jnp.asarray(sd),
                jnp.asarray(pop.loc), jnp.asarray(pop.scale))
        out, fi = _fit(
            _structure(fit.spec), args, rows.n, n_tissues=1, learn=False, method=method,
            key=jax.random.fold_in(key, i), steps=int(max_steps), lr=learning_rate,
            chunk=int(chunk), tol=float(tol), num_draws=num_draws, num_warmup=num_warmup,
            num_samples=num_samples, num_chains=num_chains, progress=interactive(progress),
            label=direction, guide=guide, df=pop.df,
        )
        theta, phi = out["theta"], out["phi"][..., 0, :]
        moved = np.asarray(apply_tissue_theta(theta, phi, fit.spec), np.float64)
        fits[direction] = DirectionFit(
            fit.spec, unpack(moved, fit.spec), cell_counts(new_calibration, direction)
        )
        flat = phi.reshape(-1, N_TISSUE)
        info[direction] = fi | {
            "n_obs": rows.n, "phi_mean": flat.mean(0).tolist(), "phi_sd": flat.std(0).tolist(),
        }
    src_meta = {"name": source.meta.get("name", ""), "method": source.method,
                "tissue": source.meta.get("tissue", ""), "source": source.meta.get("source", "")}
    meta = provenance(
        new_calibration, name=name, description=description or (
            f"transferred from {src_meta['name'] or 'a source model'} with "
            f"{len(new_calibration)} labelled sweeps ({method})"),
        fit_info={"transfer": info, "transferred_from": src_meta,
                  "population": {d: p.to_dict() for d, p in pops.items()}},
    )
    return FittedModel(fits, f"transfer-{method}", source.grid, meta)


def learn_population(
    source: FittedModel,
    calibrations: Sequence[Calibration],
    *,
    hyper: PopulationPrior | None = None,
    method: str = "svi",
    df: float | str | None = None,
    max_steps: int = 4000,
    chunk: int = 250,
    tol: float = 1e-3,
    learning_rate: float = 0.02,
    num_draws: int = 400,
    num_warmup: int = 500,
    num_samples: int = 500,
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

    Returns:
        Population prior by direction; store it with :func:`with_population`.
    """
    if method not in POPULATION_METHODS:
        raise ValueError(f"method: expected one of {POPULATION_METHODS}, got {method!r}")
    if len(calibrations) < 2:
        raise ValueError(
            f"calibrations: expected at least 2 source tissues to learn a population "
            f"spread, got {len(calibrations)} (one tissue: use default_population())"
        )
    for c in calibrations:
        check_compatible(source, c)
    hyper = hyper or default_population()
    if isinstance(df, str):
        if df != "auto":
            raise ValueError(f"df: expected None, a number > 0 or 'auto', got {df!r}")
        df = float(len(calibrations) - 1)
    if method == "moments":
        pops = _population_by_moments(
            source, calibrations, hyper, max_steps=max_steps, chunk=chunk, tol=tol,
            learning_rate=learning_rate, num_draws=num_draws, seed=seed, progress=progress)
        return {d: dataclasses.replace(p, df=df) for d, p in pops.items()}
    key = jax.random.PRNGKey(seed)
    out_pops = {}
    for i, (direction, fit) in enumerate(source.fits.items()):
        loc, sd = shape_prior(fit)
        rows = _rows(calibrations, direction, fit.spec)
        args = (rows.x, rows.tissue, rows.weight, rows.f, jnp.asarray(loc), jnp.asarray(sd),
                jnp.asarray(hyper.loc), jnp.asarray(hyper.scale))
        out, _ = _fit(
            _structure(fit.spec), args, rows.n, n_tissues=len(calibrations), learn=True,
            method=method, key=jax.random.fold_in(key, i), steps=int(max_steps),
            lr=learning_rate, chunk=int(chunk), tol=float(tol), num_draws=num_draws,
            num_warmup=num_warmup, num_samples=num_samples, num_chains=1,
            progress=interactive(progress), label=f"population {direction}",
        )
        mu = out["pop_loc"].reshape(-1, N_TISSUE)
        tau = out["pop_scale"].reshape(-1, N_TISSUE)
        scale = np.sqrt(np.mean(tau**2, axis=0) + np.var(mu, axis=0))
        out_pops[direction] = PopulationPrior(
            tuple(mu.mean(0)), tuple(np.maximum(scale, 1e-3)), len(calibrations), df
        )
    return out_pops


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


# -- evaluation helpers -----------------------------------------------------------------


def split_trials(ds: xr.Dataset) -> tuple[xr.Dataset, xr.Dataset]:
    """Split a campaign by trial parity: even trials to fit on, odd trials held out.

    Parity, not a block split: lateral trial t sweeps at shift 5 mm x (t // 5), so both
    halves cover the same shifts.
    """
    t = np.asarray(ds["trial"].values)
    if t.size < 2:
        raise ValueError(f"campaign.trial: expected at least 2 trials to split, got {t.size}")
    return ds.isel(trial=np.flatnonzero(t % 2 == 0)), ds.isel(trial=np.flatnonzero(t % 2 == 1))


#: How :func:`few_shot` picks each sweep's stiffness level.
FEW_SHOT_DESIGNS = ("stratified", "random")


def few_shot(ds: xr.Dataset, n: int, key: jax.Array, *, design: str = "stratified",
             lateral_share: float = 0.5) -> Calibration:
    """``n`` labelled sweeps drawn from a campaign, as an experimenter would take them.

    Directions: ``ceil(n * lateral_share)`` lateral sweeps spread evenly through the
    sequence, the rest longitudinal (0.5: they alternate, lateral first, so n = 5 gives 3
    lateral and 2 longitudinal; at least one of each when the campaign has both). Within
    a direction the conditions (d2, d4, d6, d8, none) are taken in a random order,
    cycling, so every condition appears before any repeats. Stiffness: ``"stratified"``
    (default) spreads a direction's m sweeps evenly over the campaign's levels (m evenly
    spaced levels, lowest and highest included, in a random order), so that a few sweeps
    still span the stiffness response; ``"random"`` draws each level uniformly. The trial
    is uniform among the valid ones.
    """
    if int(n) < 1:
        raise ValueError(f"n: expected >= 1 labelled sweeps, got {n}")
    if design not in FEW_SHOT_DESIGNS:
        raise ValueError(f"design: expected one of {FEW_SHOT_DESIGNS}, got {design!r}")
    if not 0.0 < float(lateral_share) < 1.0:
        raise ValueError(f"lateral_share: expected a fraction in (0, 1), got {lateral_share}")
    n = int(n)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    p = ds["prominence"].transpose("direction", "stiffness", "condition", "trial").values
    valid = np.isfinite(p)
    if "valid" in ds:
        valid &= ds["valid"].transpose("direction", "stiffness", "condition",
                                       "trial").values.astype(bool)
    dirs = list(ds["direction"].values.astype(str))
    ks = ds["stiffness"].values.astype(float)
    depth = ds["depth_mm"].values.astype(float)
    n_c = depth.size
    if len(dirs) == 1:
        seq = np.zeros(n, int)
    else:
        lat = dirs.index("lateral") if "lateral" in dirs else 0
        lon = 1 - lat
        n_lat = int(np.clip(np.ceil(n * float(lateral_share) - 1e-9), 1, max(n - 1, 1)))
        seq = np.full(n, lon)
        seq[np.round(np.linspace(0, n - 1, n_lat)).astype(int)] = lat
    per_dir = [int(np.sum(seq == a)) for a in range(len(dirs))]
    orders = {a: [] for a in range(len(dirs))}
    levels = {a: list(rng.permutation(np.round(np.linspace(0, ks.size - 1, m)).astype(int)))
              for a, m in enumerate(per_dir)}
    rows = []
    for j in range(n):
        a = int(seq[j])
        if not orders[a]:
            orders[a] = list(rng.permutation(n_c))
        c = orders[a].pop()
        k_planned = int(levels[a].pop()) if design == "stratified" else None
        for attempt in range(100):
            # the planned level first; a cell without a valid trial falls back to random
            k = k_planned if (k_planned is not None and attempt == 0) else int(
                rng.integers(ks.size))
            ok = np.flatnonzero(valid[a, k, c])
            if ok.size:
                t = int(rng.choice(ok))
                break
        else:
            raise ValueError(f"campaign.valid: no valid trial in {dirs[a]} condition {c}")
        rows.append((dirs[a], ks[k], depth[c], p[a, k, c, t]))
    d, k, dd, f = (np.asarray(v) for v in zip(*rows, strict=True))
    return validate(d, k, dd, f, source=f"few-shot ({n} sweeps)", min_trials=1,
                    synthetic=bool(int(ds.attrs.get("synthetic", 0))),
                    tissue=str(ds.attrs.get("tissue", "")))


def controller_grid(ds: xr.Dataset, k_detect: float | None = None) -> Grid:
    """The paper's depth grid on the campaign's stiffness levels (K_detect: the level
    nearest the paper's 0.68 Nm/rad unless given)."""
    base = Grid.paper()
    ks = ds["stiffness"].values.astype(float)
    kd = base.k_detect if k_detect is None else float(k_detect)
    kd = float(ks[np.argmin(np.abs(ks - kd))])
    return Grid(base.depths, ks, k_detect=kd)


def closed_loop(
    model: FittedModel,
    held_out: xr.Dataset,
    key: jax.Array,
    *,
    n_episodes: int = 200,
    rule: str = "min_variance",
    n_draws: int = PREDICTIVE_DRAWS,
    thresholds: Thresholds = Thresholds(),
    grid: Grid | None = None,
) -> dict:
    """Closed-loop palpation of a held-out campaign with ``model``'s predictive tables.

    ``n_episodes`` episodes per case (a nodule at 2, 4, 6, 8 mm, and none), each sweep
    resampling a held-out trial (``jaxpalp.evaluation.campaign_sense``, batched by
    ``run_batched``, scored by ``summarise``: the depth RMSE is over the detected
    episodes, detection is P(N) >= ``thresholds.p_nodule``). The tables are
    ``models.predictive_table(model, grid, direction, n_draws)``, so the remaining
    parameter uncertainty of a transfer is integrated.

    Returns:
        dict: rmse_mm, max_abs_error_mm, detection_rate, false_positive_rate,
        median_sweeps, and ``summary`` (``summarise``'s per-case dict).
    """
    from jaxpalp.evaluation import campaign_episode, protocol_cells, run_batched, summarise

    from .evaluation import CASE_DEPTHS_MM, condition_lookup, held_out_prominences

    grid = controller_grid(held_out) if grid is None else grid
    prom = jnp.asarray(held_out_prominences(held_out, grid))
    tables = {d: predictive_table(model, grid, d, n_draws) for d in DIRECTIONS}
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], thresholds=thresholds,
                      rule=rule)
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    cells = protocol_cells(grid, CASE_DEPTHS_MM, int(n_episodes))
    out, _ = run_batched(ctrl, None, cells, key, chunk=4096,
                         episode=(campaign_episode, (prom, look)))
    summary = summarise(out, grid.depths, thresholds.p_nodule)
    o = summary["overall"]
    return {
        "rmse_mm": o["depth_rmse_mm"],
        "max_abs_error_mm": o["depth_max_abs_error_mm"],
        "detection_rate": o["detection_rate"],
        "false_positive_rate": o["false_positive_rate"],
        "median_sweeps": o["sweeps_median_all"],
        "summary": summary,
    }
