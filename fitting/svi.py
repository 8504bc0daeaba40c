"""Stochastic variational inference of the likelihood mixtures (NumPyro SVI with optax).

One fit per direction (the two directions share no parameter). The optimiser runs in
jitted ``lax.scan`` chunks of ``chunk`` steps; between chunks (in Python, outside the
trace) the mean loss of the chunk is compared with the previous one, and the fit stops
when it decreased by less than ``tol`` nats per observation *or* by less than twice the
standard error of that difference (from the spread of the chunk's per-step losses): the
trend is then below the Monte Carlo noise of the ELBO estimate. A fixed tolerance alone
sits at that noise on the whole campaign (chunk-to-chunk differences of +-5e-4 nats per
observation once converged, against ``tol`` = 2e-4), so whether it fired was chance, and
the fit often ran to its step budget. A tqdm bar shows progress when interactive.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpyro.infer import SVI, Trace_ELBO, init_to_value
from numpyro.infer.autoguide import AutoDelta, AutoMultivariateNormal, AutoNormal

from jaxpalp.grid import Grid
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.mixture import DEFAULT_FAMILY, MixtureSpec, likelihood_model, prior, unpack

from ._prepare import Problem, interactive, problems, provenance, structure_of

GUIDES = {"normal": AutoNormal, "mvn": AutoMultivariateNormal, "delta": AutoDelta}


@functools.lru_cache(maxsize=8)
def default_optimizer(learning_rate: float = 0.02) -> optax.GradientTransformation:
    """Adam with global-norm clipping (10): robust on the first, steep steps.

    Cached, so that equal learning rates give the same object and share compiled runners.
    """
    return optax.chain(optax.clip_by_global_norm(10.0), optax.adam(learning_rate))


class _Runner(NamedTuple):
    guide: object
    init: object
    run_chunk: object
    sample: object


@functools.lru_cache(maxsize=16)
def _runner(structure: MixtureSpec, guide: str, optimizer, chunk: int, num_draws: int):
    """Jitted init / chunk / posterior-sampling functions of one model structure.

    Keyed on the spec's *structure* (family, components, degrees; the data scaling is in
    the design), so both directions and repeated fits reuse one compiled program.
    """

    def model(x, f=None):
        likelihood_model(x, f, spec=structure)

    # start at the prior mean (deterministic; sampling a median costs a compile)
    start = {"theta": jnp.asarray(prior(structure)[0])}
    g = GUIDES[guide](model, init_loc_fn=init_to_value(values=start))
    svi = SVI(model, g, optimizer, Trace_ELBO())

    @jax.jit
    def run_chunk(state, x, f):
        return jax.lax.scan(lambda s, _: svi.update(s, x, f), state, None, length=chunk)

    if guide == "delta":
        def sample(key, params):
            return g.median(params)["theta"][None]
    else:
        def sample(key, params):
            return g.sample_posterior(key, params, sample_shape=(num_draws,))["theta"]

    # init stays eager: the guide keeps its prototype (shapes, initial values) as state,
    # which must be concrete, not tracers of one jit trace reused by the next data shape
    return _Runner(g, svi.init, run_chunk, jax.jit(sample)), svi


def _fit_one(
    prob: Problem, key, *, guide: str, optimizer, max_steps: int, chunk: int, tol: float,
    num_draws: int, progress: bool,
):
    structure = structure_of(prob.spec)
    runner, svi = _runner(structure, guide, optimizer, chunk, num_draws)
    k_init, k_draw = jax.random.split(key)
    state = runner.init(k_init, prob.x, prob.f)
    n = int(prob.f.shape[0])
    means, ses, steps, converged = [], [], 0, False
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc=f"SVI {prob.direction}", leave=False)
    while steps < max_steps:
        state, losses = runner.run_chunk(state, prob.x, prob.f)
        steps += chunk
        m = float(np.mean(np.asarray(losses)))
        if not np.isfinite(m):
            raise FloatingPointError(
                f"SVI {prob.direction}: the loss became {m} after {steps} steps; lower "
                f"learning_rate"
            )
        means.append(m)
        # standard error of the chunk mean: the ELBO estimates of successive steps are
        # (nearly) independent Monte Carlo draws around the trend
        ses.append(float(np.std(np.asarray(losses))) / np.sqrt(chunk))
        if bar is not None:
            bar.update(chunk)
            bar.set_postfix(loss_per_obs=f"{m / n:.4f}")
        if len(means) >= 2:
            decrease = means[-2] - means[-1]
            noise = 2.0 * np.hypot(ses[-1], ses[-2])
            if decrease < max(tol * n, noise):
                converged = True
                break
    if bar is not None:
        bar.close()
    theta = np.asarray(runner.sample(k_draw, svi.get_params(state)), np.float64)[None]
    info = {
        "steps": steps, "converged": converged, "guide": guide,
        "loss_per_obs_by_chunk": [float(v / n) for v in means], "chunk": chunk, "n_obs": n,
    }
    return DirectionFit(prob.spec, unpack(theta, prob.spec), prob.n_obs), info


def fit_svi(
    calibration: Calibration,
    *,
    family: str | dict[str, str] = DEFAULT_FAMILY,
    n_components: int = 3,
    depth_degree: int = 3,
    stiffness_degree: int = 3,
    guide: str = "normal",
    optimizer: optax.GradientTransformation | None = None,
    learning_rate: float = 0.02,
    max_steps: int = 6000,
    chunk: int = 250,
    tol: float = 2e-4,
    num_draws: int = 400,
    seed: int = 0,
    progress: bool | None = None,
    directions: tuple[str, ...] | None = None,
    grid: Grid | None = None,
    name: str = "",
    description: str = "",
) -> FittedModel:
    """Fit the mixture of :mod:`models.mixture` to each direction by SVI.

    Args:
        calibration: validated calibration rows (``fitting.data``).
        family: component family, or a dict by direction.
        n_components: mixture components C.
        depth_degree, stiffness_degree: Legendre degrees of the smooth parametrisation.
        guide: autoguide: "normal" (mean-field ``AutoNormal``), "mvn"
            (``AutoMultivariateNormal``) or "delta" (MAP, one draw).
        optimizer: an optax ``GradientTransformation``; default
            :func:`default_optimizer` (``learning_rate``).
        max_steps: step budget per direction.
        chunk: steps per jitted chunk (the convergence check's window).
        tol: convergence: decrease of the chunk-mean loss below ``tol`` nats / observation
            or below twice its standard error (module docstring).
        num_draws: guide draws kept as the posterior sample.
        seed: PRNG seed.
        progress: tqdm bars (default: when stderr is a terminal).
        directions: which directions to fit (default: all present).
        grid: the controller grid recorded in the model (default ``Grid.paper()``).
        name, description: provenance recorded in the model file.

    Returns:
        A :class:`models.FittedModel` (method "svi"); ``meta["fit_info"]`` has the steps,
        convergence flag and chunk losses per direction.
    """
    if guide not in GUIDES:
        raise ValueError(f"guide: expected one of {tuple(GUIDES)}, got {guide!r}")
    for name_, v, lo in (("max_steps", max_steps, 1), ("chunk", chunk, 1), ("num_draws",
                                                                             num_draws, 1)):
        if int(v) < lo:
            raise ValueError(f"{name_}: expected an integer >= {lo}, got {v!r}")
    opt = optimizer if optimizer is not None else default_optimizer(learning_rate)
    probs = problems(
        calibration, family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, directions=directions,
    )
    key = jax.random.PRNGKey(seed)
    fits, info = {}, {}
    for i, prob in enumerate(probs):
        fits[prob.direction], info[prob.direction] = _fit_one(
            prob, jax.random.fold_in(key, i), guide=guide, optimizer=opt,
            max_steps=int(max_steps), chunk=int(chunk), tol=float(tol),
            num_draws=int(num_draws), progress=interactive(progress),
        )
    meta = provenance(calibration, name=name, description=description, fit_info=info)
    return FittedModel(fits, "svi", grid or Grid.paper(), meta)
