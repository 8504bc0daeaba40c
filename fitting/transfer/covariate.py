r"""The covariate-conditioned likelihood (:mod:`models.covariate`): its fit on a pooled
library of tissues, zero-shot models for a described phantom, few-shot transfer with
covariates, and its file.

- :func:`fit_covariate_model`: SVI or NUTS on the one inference runner
  (:mod:`fitting.inference`) over T tissues' calibrations and their covariates, the shared
  shape's prior from a model fitted on their pooled rows (``fitting.fit_svi``).
- :func:`zero_shot`: a :class:`models.FittedModel` for a new phantom from its covariates
  alone. The latent tissue effect is *integrated out as a mixture over quadrature nodes*:
  draw s of the model pairs posterior draw s of (theta, b, W, tau) with node z_s of a
  scrambled Sobol sequence mapped through the normal quantile (randomised quasi-Monte
  Carlo over N(0, I_7)), phi_s = b_s + B(c) W_s + tau_s z_s, and ``predictive_table``'s
  equal-weight mixture over the draws is then the predictive with the latent effect
  marginalised. Not a moment-matched widening: the tissue parameters move the mixture's
  location, contrast and noise *jointly* and the prominence's family is a truncated
  normal, so a widened single density would misplace mass near F = 0 and lose the
  correlation of offset with noise; the node mixture keeps both, and needs no change of
  the controller's tables (they already are mixtures over draws).
- :func:`population_for`: the moment-matched normal of the same predictive of phi, the
  population prior of :func:`fitting.transfer.transfer`; :func:`few_shot_transfer` is
  today's transfer path with it (the shared shape and the covariates' prediction).
- :func:`covariates_from_map`: a phantom map's covariates (``jaxpalp.lab.phantom_map``).
- :func:`save_covariate_model` / :func:`load_covariate_model`: one netCDF likelihood-model
  file (schema ``jaxpalp.likelihood_model``) whose draws are the shared shape's and whose
  ``fit_info["covariate"]`` block (schema ``jaxpalp.covariate_model``) holds the
  covariates' spec and the draws of (b, W, tau).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxpalp.grid import DIRECTIONS
from jaxpalp.io import check_schema
from models.calibration import Calibration
from models.covariate import (
    COVARIATE_SCHEMA,
    COVARIATE_SCHEMA_VERSION,
    COVARIATES,
    DEGREE_SHRINK,
    CovariateSpec,
    covariate_model,
)
from models.fitted import DirectionFit, FittedModel, read_netcdf, write_netcdf
from models.hierarchical import (
    DEFAULT_POPULATION_SCALE,
    N_TISSUE,
    TISSUE_PARAMS,
    PopulationPrior,
    apply_tissue_theta,
    check_spec,
)
from models.mixture import MixtureSpec, unpack

from .._prepare import interactive, structure_of
from ..inference import (
    LEARNING_RATE,
    check_guide,
    default_optimizer,
    nuts_sampler,
    run_nuts,
    run_svi,
    svi_program,
)
from .hierarchy import _rows, shape_prior
from .inputs import check_compatible

__all__ = [
    "DEFAULT_COVARIATES", "DEFAULT_COVARIATE_MODEL", "STORED_DRAWS", "CovariateFit",
    "CovariateModel", "covariate_model_of", "covariates_from_map", "few_shot_transfer",
    "fit_covariate_model", "load_covariate_model", "load_default_covariate_model",
    "phi_draws", "population_for", "save_covariate_model", "zero_shot",
]

#: The covariates a library fit uses by default, and those that may be unknown later.
DEFAULT_COVARIATES = ("shear_modulus_kpa", "thickness_mm", "nodule_diameter_mm",
                      "speed_mm_s", "indentation_mm")
DEFAULT_OPTIONAL = ("shear_modulus_kpa",)
#: Joint posterior draws kept in a covariate model's file (thinned evenly).
STORED_DRAWS = 128
#: Sites a covariate fit returns.
SITES = ("theta", "cov_intercept", "cov_weights", "tau", "phi")
#: NUTS target acceptance (the latent effect's scale is a funnel).
NUTS_TARGET_ACCEPT = 0.9


@dataclasses.dataclass(frozen=True)
class CovariateFit:
    """One direction's covariate part: spec and joint draws (S = draws).

    Args:
        covariates: the :class:`models.covariate.CovariateSpec`.
        intercept: draws of b, shape (S, 7).
        weights: draws of W, shape (S, n_basis, 7).
        tau: draws of the latent effect's sd, shape (S, 7).
        n_tissues: tissues it was learnt from.
    """

    covariates: CovariateSpec
    intercept: np.ndarray
    weights: np.ndarray
    tau: np.ndarray
    n_tissues: int

    def __post_init__(self):
        s = np.asarray(self.intercept).shape[0]
        want = {"intercept": (s, N_TISSUE), "weights": (s, self.covariates.n_basis, N_TISSUE),
                "tau": (s, N_TISSUE)}
        for name, shape in want.items():
            a = np.asarray(getattr(self, name), np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"covariate fit.{name}: expected finite values of shape "
                                 f"{shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.tau < 0):
            raise ValueError("covariate fit.tau: expected values >= 0")

    @property
    def n_draws(self) -> int:
        return self.intercept.shape[0]


@dataclasses.dataclass(frozen=True)
class CovariateModel:
    """A covariate-conditioned likelihood: the shared shape and, per direction, the
    covariates' effect on the tissue parameters.

    Args:
        shape: the shared shape's draws (a plain likelihood model: phi = 0, no phantom in
            particular); draw s of a direction pairs with draw s of its covariate fit.
        fits: direction -> :class:`CovariateFit`.
    """

    shape: FittedModel
    fits: dict

    def __post_init__(self):
        for d, cf in self.fits.items():
            if d not in self.shape.fits:
                raise ValueError(f"covariate model: a covariate fit for {d!r} but no shape")
            if self.shape.fit(d).n_draws != cf.n_draws:
                raise ValueError(
                    f"covariate model.{d}: {self.shape.fit(d).n_draws} shape draws but "
                    f"{cf.n_draws} covariate draws (they are joint draws, paired by index)")
            check_spec(self.shape.fit(d).spec)

    def needs(self) -> dict[str, tuple[str, ...]]:
        """The covariates each direction needs (required ones)."""
        return {d: tuple(n for n in cf.covariates.names if n not in cf.covariates.optional)
                for d, cf in self.fits.items()}


def _by_direction(covariates: dict, directions, where: str) -> dict[str, dict]:
    """``{direction: {name: value}}`` from per-direction or shared covariates."""
    if not isinstance(covariates, dict):
        raise TypeError(f"{where}: expected a dict of covariates, got "
                        f"{type(covariates).__name__}")
    if any(k in DIRECTIONS for k in covariates):
        missing = [d for d in directions if d not in covariates]
        if missing:
            raise ValueError(f"{where}: expected covariates for {list(directions)}, "
                             f"missing {missing}")
        return {d: dict(covariates[d]) for d in directions}
    return {d: dict(covariates) for d in directions}


# ---------------------------------------------------------------------------------------
# The fit
# ---------------------------------------------------------------------------------------


def _model(structure: MixtureSpec, n_tissues: int):
    def model(x, tissue, weight, f, basis, degree_scale, shape_loc, shape_scale, hyper):
        covariate_model(x, tissue, weight, f, spec=structure, n_tissues=n_tissues,
                        basis=basis, degree_scale=degree_scale, shape_loc=shape_loc,
                        shape_scale=shape_scale, hyper_scale=hyper)

    return model


def _init_values(n_theta: int, n_tissues: int, n_basis: int) -> dict:
    """Data-free start: the pooled shape, no covariate effect, unit latent spread."""
    return {"shape_z": jnp.zeros(n_theta), "cov_b_z": jnp.zeros(N_TISSUE),
            "cov_omega_h": jnp.ones(N_TISSUE), "cov_w_z": jnp.zeros((n_basis, N_TISSUE)),
            "tau_h": jnp.ones(N_TISSUE), "z": jnp.zeros((n_tissues, N_TISSUE))}


@functools.lru_cache(maxsize=8)
def _svi_program(structure, n_theta, n_tissues, n_basis, guide, learning_rate, chunk):
    return svi_program(_model(structure, n_tissues), guide=guide,
                       init_values=_init_values(n_theta, n_tissues, n_basis),
                       optimizer=default_optimizer(learning_rate), chunk=chunk, sites=SITES)


@functools.lru_cache(maxsize=4)
def _nuts_sampler(structure, n_theta, n_tissues, n_basis, num_warmup, num_samples,
                  num_chains, progress):
    return nuts_sampler(_model(structure, n_tissues), num_warmup=num_warmup,
                        num_samples=num_samples, num_chains=num_chains,
                        target_accept=NUTS_TARGET_ACCEPT,
                        init_values=_init_values(n_theta, n_tissues, n_basis),
                        progress=progress)


def fit_covariate_model(
    shape: FittedModel,
    calibrations: Sequence[Calibration],
    covariates: Sequence[dict],
    *,
    names: Sequence[str] = DEFAULT_COVARIATES,
    optional: Sequence[str] | None = None,
    degree: int = 2,
    method: str = "svi",
    guide: str = "mvn",
    shape_inflation: float = 1.0,
    max_steps: int = 4000,
    chunk: int = 250,
    tol: float = 1e-3,
    learning_rate: float = LEARNING_RATE,
    num_draws: int = 400,
    num_warmup: int = 500,
    num_samples: int = 500,
    num_chains: int = 1,
    stored_draws: int = STORED_DRAWS,
    seed: int = 0,
    progress: bool | None = None,
    name: str = "",
) -> CovariateModel:
    """Fit :func:`models.covariate.covariate_model` per direction on T tissues.

    Args:
        shape: a model fitted on the tissues' pooled rows (``fitting.fit_svi(concat(...))``):
            its posterior is the shared shape's prior.
        calibrations: one calibration per tissue (T >= 2; simulated phantoms of a library,
            real calibrations of a lab, or both).
        covariates: one dict per tissue: ``{name: value}`` shared by both directions, or
            ``{direction: {name: value}}`` (the indentation differs by direction).
        names: the covariates the model uses (``models.covariate.COVARIATES``); their span
            is the tissues' (each must vary across the tissues).
        optional: names that may be unknown at prediction time (default: those of
            :data:`DEFAULT_OPTIONAL` among ``names``).
        degree: Legendre degree per covariate.
        method, guide: "svi" (guide "mvn", "normal" or "delta") or "nuts".
        shape_inflation: factor on the pooled posterior's sd for the shared shape.
        max_steps, chunk, tol, learning_rate, num_draws: SVI settings.
        num_warmup, num_samples, num_chains: NUTS settings.
        stored_draws: joint draws kept (thinned evenly; the file's size).
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        name: the model's name.

    Raises:
        ValueError: fewer than 2 tissues, a covariate missing or constant over the
            tissues, a calibration the shape cannot take (``check_compatible``).
    """
    if method not in ("svi", "nuts"):
        raise ValueError(f"method: expected 'svi' or 'nuts', got {method!r}")
    check_guide(guide)
    cals = list(calibrations)
    if len(cals) < 2 or len(covariates) != len(cals):
        raise ValueError(f"calibrations / covariates: expected one covariate dict per "
                         f"tissue and at least 2 tissues, got {len(cals)} calibrations and "
                         f"{len(covariates)} covariate dicts")
    for c in cals:
        check_compatible(shape, c, min_sweeps=1)
    names = tuple(names)
    if optional is None:
        optional = tuple(n for n in DEFAULT_OPTIONAL if n in names)
    key = jax.random.PRNGKey(seed)
    out_fits, out_cov, info = {}, {}, {}
    for i, (direction, fit) in enumerate(shape.fits.items()):
        check_spec(fit.spec)
        per = [_by_direction(c, shape.fits, f"covariates[{t}]")[direction]
               for t, c in enumerate(covariates)]
        values = np.asarray([[_value(p, n, f"covariates[{t}].{direction}") for n in names]
                             for t, p in enumerate(per)], np.float64)
        spec = CovariateSpec.spanning(names, values, degree, optional)
        basis = spec.basis(values)
        dscale = DEGREE_SHRINK ** (spec.basis_degrees - 1.0)
        loc, sd = shape_prior(fit, shape_inflation)
        rows = _rows(cals, direction, fit.spec)
        hyper = np.asarray(DEFAULT_POPULATION_SCALE, np.float64)
        args = (rows.x, rows.tissue, rows.weight, rows.f, jnp.asarray(basis),
                jnp.asarray(dscale), jnp.asarray(loc), jnp.asarray(sd), jnp.asarray(hyper))
        structure, n_t = structure_of(fit.spec), len(cals)
        k = jax.random.fold_in(key, i)
        if method == "svi":
            program = _svi_program(structure, loc.size, n_t, spec.n_basis, guide,
                                   float(learning_rate), int(chunk))
            draws, fi = run_svi(program, args, k, n_obs=rows.n, max_steps=int(max_steps),
                                tol=float(tol), num_draws=int(num_draws),
                                progress=interactive(progress),
                                label=f"covariate SVI {direction}")
            fi = {"method": "svi", **fi}
        else:
            mcmc = _nuts_sampler(structure, loc.size, n_t, spec.n_basis, int(num_warmup),
                                 int(num_samples), int(num_chains),
                                 bool(interactive(progress)))
            res = run_nuts(mcmc, args, k, sites=SITES)
            draws = {s: v.reshape((-1, *v.shape[2:])) for s, v in res.draws.items()}
            fi = {"method": "nuts", **res.info, "n_obs": rows.n}
        total = draws["theta"].shape[0]
        idx = np.linspace(0, total - 1, min(int(stored_draws), total)).round().astype(int)
        theta = draws["theta"][idx]
        out_fits[direction] = DirectionFit(
            fit.spec, {b: v[None] for b, v in unpack(theta, fit.spec).items()}, fit.n_obs)
        out_cov[direction] = CovariateFit(spec, draws["cov_intercept"][idx],
                                          draws["cov_weights"][idx], draws["tau"][idx], n_t)
        phi = draws["phi"].reshape(-1, n_t, N_TISSUE)
        info[direction] = fi | {"phi_mean_by_tissue": phi.mean(0).round(4).tolist(),
                                "tau_mean": draws["tau"].mean(0).round(4).tolist()}
    meta = {"name": name or "covariate model", "synthetic": bool(shape.meta.get("synthetic")),
            "description": f"covariate-conditioned likelihood over {len(cals)} tissues "
                           f"({', '.join(names)})",
            "source": shape.meta.get("source", ""), "tissue": "covariate model",
            "fit_info": {"covariate_fit": info}}
    model = CovariateModel(FittedModel(out_fits, f"covariate-{method}", shape.grid, meta),
                           out_cov)
    return _with_block(model)


def _value(p: dict, n: str, where: str) -> float:
    if n not in p or p[n] is None:
        raise ValueError(f"{where}.{n}: the covariate fit needs the {COVARIATES.get(n, n)} "
                         f"of every tissue; it is missing")
    v = float(p[n])
    if not np.isfinite(v):
        raise ValueError(f"{where}.{n}: expected a finite value, got {v}")
    return v


# ---------------------------------------------------------------------------------------
# Prediction: zero-shot, population for a few-shot transfer
# ---------------------------------------------------------------------------------------


def _nodes(n: int, dim: int, seed: int) -> np.ndarray:
    """n scrambled-Sobol points in (0, 1)^dim (randomised QMC; plain uniform if n is not
    a power of two would unbalance Sobol, so the first n of 2^ceil(log2 n) are used)."""
    from scipy.stats import qmc

    m = int(np.ceil(np.log2(max(int(n), 1))))
    u = qmc.Sobol(d=dim, scramble=True, seed=int(seed)).random_base2(m)[: int(n)]
    return np.clip(u, 1e-6, 1 - 1e-6)


def phi_draws(model: CovariateModel, covariates: dict, n: int, *, seed: int = 0,
              where: str = "covariates",
              extrapolate: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Draws of a new tissue's phi under the covariate model (module docstring);
    ``extrapolate``: warn instead of refusing covariates far outside the span.

    Returns:
        direction -> (index of the paired shape draw, shape (n,); phi, shape (n, 7)).

    Raises:
        ValueError: a required covariate missing, or one too far outside the span
            (:meth:`models.covariate.CovariateSpec.check_span`; warns when outside).
    """
    from scipy.stats import norm

    per = _by_direction(covariates, model.fits, where)
    out = {}
    for i, (d, cf) in enumerate(model.fits.items()):
        spec = cf.covariates
        c = spec.as_array(per[d], f"{where}.{d}" if len(model.fits) > 1 else where,
                          extrapolate=extrapolate)
        unknown = np.flatnonzero(~np.isfinite(c))
        u = _nodes(n, N_TISSUE + unknown.size, seed + 7919 * i)
        z = norm.ppf(u[:, :N_TISSUE])
        cc = np.broadcast_to(c, (u.shape[0], c.size)).copy()
        lo, hi = np.asarray(spec.lo), np.asarray(spec.hi)
        for j, col in enumerate(unknown):  # an unknown optional covariate: uniform on span
            cc[:, col] = lo[col] + u[:, N_TISSUE + j] * (hi[col] - lo[col])
        # node j pairs with draw j S // n: equal contiguous blocks of Sobol nodes per draw
        # (a block of 2^k nodes is itself balanced), or n evenly spaced draws if n <= S
        idx = (np.arange(u.shape[0]) * cf.n_draws) // u.shape[0]
        basis = spec.basis(cc)
        phi = (cf.intercept[idx] + np.einsum("si,sip->sp", basis, cf.weights[idx])
               + cf.tau[idx] * z)
        out[d] = (idx, phi)
    return out


def zero_shot(model: CovariateModel, covariates: dict, *, n_nodes: int = 32, seed: int = 0,
              extrapolate: bool = False, name: str = "",
              description: str = "") -> FittedModel:
    """A likelihood model for a described phantom with no sweeps (module docstring).

    Args:
        model: the covariate model.
        covariates: the phantom's (``{name: value}`` or by direction;
            :func:`covariates_from_map`).
        n_nodes: latent-effect nodes = draws of the returned model (use
            ``predictive_table(..., n_draws=n_nodes)`` to integrate them all).
        seed: the nodes' scrambling.
        extrapolate: accept covariates beyond ``models.covariate.MAX_EXTRAPOLATION`` of
            the library's span (with a warning) instead of refusing them.
        name, description: provenance.

    Returns:
        A :class:`models.FittedModel` (method "covariate-zero-shot"); ``fit_info`` holds
        the covariates and the phi predictive's mean and sd per direction, and carries
        the population prior (:func:`population_for`) so that a later few-shot transfer
        from its *shape* can use it.
    """
    if int(n_nodes) < 1:
        raise ValueError(f"n_nodes: expected >= 1, got {n_nodes}")
    draws = phi_draws(model, covariates, int(n_nodes), seed=seed, extrapolate=extrapolate)
    fits, info = {}, {}
    for d, (idx, phi) in draws.items():
        sf = model.shape.fit(d)
        theta = _packed(sf)[idx]
        moved = np.asarray(apply_tissue_theta(jnp.asarray(theta), jnp.asarray(phi), sf.spec),
                           np.float64)
        fits[d] = DirectionFit(sf.spec, {b: v[None] for b, v in
                                         unpack(moved, sf.spec).items()}, sf.n_obs)
        info[d] = {"phi_mean": phi.mean(0).round(5).tolist(),
                   "phi_sd": phi.std(0).round(5).tolist()}
    meta = {"name": name or "zero-shot", "synthetic": bool(model.shape.meta.get("synthetic")),
            "description": description or "zero-shot from a covariate model (no sweeps)",
            "source": model.shape.meta.get("name", ""), "tissue": "",
            "fit_info": {"zero_shot": {"covariates": _jsonable(covariates), "nodes":
                                       int(n_nodes), "integration": "sobol-node mixture",
                                       "by_direction": info}}}
    return FittedModel(fits, "covariate-zero-shot", model.shape.grid, meta)


def population_for(model: CovariateModel, covariates: dict, *, n: int = 1024,
                   seed: int = 0, extrapolate: bool = False) -> dict[str, PopulationPrior]:
    """The population prior of a new tissue with these covariates: the moment-matched
    normal of :func:`phi_draws` (mean, sd over ``n`` node x posterior draws)."""
    out = {}
    for d, (_, phi) in phi_draws(model, covariates, n, seed=seed,
                                 extrapolate=extrapolate).items():
        out[d] = PopulationPrior(tuple(phi.mean(0)), tuple(np.maximum(phi.std(0), 1e-3)),
                                 model.fits[d].n_tissues)
    return out


def few_shot_transfer(model: CovariateModel, covariates: dict, new_calibration: Calibration,
                      *, extrapolate: bool = False, **kw) -> FittedModel:
    """Few-shot transfer with covariates: :func:`fitting.transfer.transfer` of the shared
    shape with :func:`population_for`'s prior (keyword arguments go to ``transfer``)."""
    from .api import transfer

    pops = population_for(model, covariates, seed=int(kw.get("seed", 0)),
                          extrapolate=extrapolate)
    out = transfer(model.shape, new_calibration, population=pops, **kw)
    meta = dict(out.meta)
    fi = dict(meta.get("fit_info") or {})
    fi["covariates"] = _jsonable(covariates)
    meta["fit_info"] = fi
    return dataclasses.replace(out, meta=meta)


def _packed(fit: DirectionFit) -> np.ndarray:
    from models.mixture import pack

    return np.asarray(pack({k: np.asarray(v, np.float64) for k, v in
                            fit.flat_draws().items()}, fit.spec), np.float64)


def _jsonable(c):
    if isinstance(c, dict):
        return {str(k): _jsonable(v) for k, v in c.items()}
    return None if c is None else float(c)


# ---------------------------------------------------------------------------------------
# Phantom maps
# ---------------------------------------------------------------------------------------


def covariates_from_map(phantom_map, *, speed_mm_s: float | None = None,
                        indentation_mm: dict | None = None,
                        shear_modulus_kpa: float | None = None) -> dict[str, dict]:
    """The covariates of a phantom map (``jaxpalp.lab.phantom_map.PhantomMap`` or a path) by
    direction.

    Thickness: the map's ``thickness_mm``. Nodule diameter: its nodules' (one diameter;
    a map without nodules has none). Modulus: ``shear_modulus_kpa`` if given, else the
    map's ``tissue.shear_modulus_kpa``, else its ``simulation.shear_modulus_kpa``, else
    unknown (None). Speed and indentation are the protocol's, not the phantom's: the
    given ones, else the simulator protocol's defaults (30 mm/s; 25 / 4 mm).

    Raises:
        ValueError: nodules of several diameters, a bad value (named).
    """
    from jaxpalp.lab.phantom_map import PhantomMap, load_map
    from jaxpalp.sim.protocol import default_protocol

    m = phantom_map if isinstance(phantom_map, PhantomMap) else load_map(phantom_map)
    diam = sorted({float(n.diameter_mm) for n in m.nodules})
    if len(diam) > 1:
        raise ValueError(f"phantom.nodules: expected one nodule diameter for the covariate "
                         f"model, got {diam} mm")
    mod = shear_modulus_kpa
    if mod is None:
        mod = m.tissue.get("shear_modulus_kpa", m.simulation.get("shear_modulus_kpa"))
    out = {}
    for d in DIRECTIONS:
        over = {}
        if speed_mm_s is not None:
            over["speed_mm_s"] = float(speed_mm_s)
        if indentation_mm and d in indentation_mm:
            over["indentation_mm"] = float(indentation_mm[d])
        p = default_protocol(d, **over)
        out[d] = {"thickness_mm": float(m.thickness_mm),
                  "nodule_diameter_mm": diam[0] if diam else None,
                  "speed_mm_s": float(p.speed_mm_s), "indentation_mm": float(p.indentation_mm),
                  "shear_modulus_kpa": None if mod is None else float(mod)}
    return out


# ---------------------------------------------------------------------------------------
# The file
# ---------------------------------------------------------------------------------------


def _with_block(model: CovariateModel) -> CovariateModel:
    """The model with its covariate block written into the shape's ``fit_info``."""
    block = {"schema": COVARIATE_SCHEMA, "schema_version": COVARIATE_SCHEMA_VERSION,
             "tissue_params": list(TISSUE_PARAMS), "directions": {}}
    for d, cf in model.fits.items():
        block["directions"][d] = {
            "covariates": cf.covariates.to_dict(), "n_tissues": cf.n_tissues,
            "intercept": _round(cf.intercept), "weights": _round(cf.weights),
            "tau": _round(cf.tau)}
    meta = dict(model.shape.meta)
    fi = dict(meta.get("fit_info") or {})
    fi["covariate"] = block
    meta["fit_info"] = fi
    return CovariateModel(dataclasses.replace(model.shape, meta=meta), model.fits)


def _round(a: np.ndarray) -> list:
    return np.asarray([float(f"{v:.6g}") for v in np.ravel(a)]).reshape(a.shape).tolist()


def covariate_model_of(model: FittedModel, where: str = "model") -> CovariateModel:
    """The :class:`CovariateModel` stored in a likelihood model's ``fit_info``.

    Raises:
        ValueError: the model has no covariate block (a plain fit or transfer), another
            schema / version, or a wrong field (named).
    """
    block = (model.meta.get("fit_info") or {}).get("covariate")
    if block is None:
        raise ValueError(
            f"{where}: not a covariate model (no fit_info.covariate block): fit one with "
            f"fitting.transfer.fit_covariate_model on a library of phantoms")
    check_schema(block, COVARIATE_SCHEMA, COVARIATE_SCHEMA_VERSION, f"{where}.covariate")
    if list(block.get("tissue_params", [])) != list(TISSUE_PARAMS):
        raise ValueError(f"{where}.covariate.tissue_params: expected {list(TISSUE_PARAMS)}")
    fits = {}
    for d, v in (block.get("directions") or {}).items():
        w = f"{where}.covariate.directions.{d}"
        try:
            spec = CovariateSpec.from_dict(v["covariates"], f"{w}.covariates")
            fits[d] = CovariateFit(spec, np.asarray(v["intercept"], np.float64),
                                   np.asarray(v["weights"], np.float64),
                                   np.asarray(v["tau"], np.float64), int(v["n_tissues"]))
        except KeyError as e:
            raise ValueError(f"{w}: missing field {e}") from e
    if not fits:
        raise ValueError(f"{where}.covariate.directions: expected a fit per direction, got "
                         f"none")
    return CovariateModel(model, fits)


def save_covariate_model(model: CovariateModel, path: str | os.PathLike) -> None:
    """Write a covariate model as one likelihood-model netCDF file."""
    write_netcdf(_with_block(model).shape, path)


def load_covariate_model(path: str | os.PathLike) -> CovariateModel:
    """Read a covariate model written by :func:`save_covariate_model`."""
    return covariate_model_of(read_netcdf(path), os.fspath(path))


#: The shipped covariate model (``models`` package data; synthetic): fitted by
#: ``benchmarks/eval_transfer.py --covariate`` (full sizes) on 16 simulated library
#: phantoms and the source phantom (degree 1; its span is in its ``CovariateSpec``;
#: docs/transfer.md).
DEFAULT_COVARIATE_MODEL = "synthetic_covariate_v2.nc"


def load_default_covariate_model() -> CovariateModel:
    """The shipped covariate model (:data:`DEFAULT_COVARIATE_MODEL`)."""
    from importlib import resources

    ref = resources.files("models") / "data" / DEFAULT_COVARIATE_MODEL
    with resources.as_file(ref) as p:
        return load_covariate_model(p)
