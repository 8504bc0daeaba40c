"""The one inference runner of :mod:`fitting`: SVI with optax, and NUTS, on any NumPyro model.

``fit_svi`` / ``fit_nuts`` (the likelihood mixtures) and ``fitting.transfer`` (the
hierarchical model of a new tissue, the population prior) build their model, its
starting values and its arguments, and hand them here. Nothing of the optimisation loop,
its stop rule, the guides or the NUTS set-up is written anywhere else.

SVI: :func:`svi_program` compiles, for one model, a jitted init, a jitted chunk of
``chunk`` optimiser steps (``lax.scan``) and a jitted posterior draw (``Predictive``, so
deterministic sites such as a transfer's ``theta`` / ``phi`` come back too).
:func:`run_svi` runs chunks until :func:`chunk_converged` says the trend is spent, or the
step budget is.

Stop rule (between chunks, in Python, outside the trace): the mean loss of the last chunk
is compared with the mean of the chunk two before it, and the fit stops when it decreased
by less than ``tol`` nats per observation and chunk *or* by less than twice the standard
error of that difference (from the spread of the two chunks' per-step losses; the ELBO
estimates of successive steps are nearly independent Monte Carlo draws around the trend).
A loss that went *up* stops it too. A fixed tolerance alone would sit at the ELBO's own
noise on a whole campaign and far below it on a few-shot transfer; the standard-error term
makes the rule fire on the trend, not on chance, and the lag of two chunks doubles the
trend seen against the same noise, so a slow steady drift (a far tissue moving through a
heavy-tailed population) is not stopped early.

NUTS: :func:`nuts_sampler` builds the ``MCMC`` object (compiled once per model when the
caller caches it, ``jit_model_args=True``); :func:`run_nuts` runs it and returns the draws
grouped by chain with the divergence count and the mean leapfrog steps per draw.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import numpy as np
import optax
from numpyro.infer import MCMC, NUTS, SVI, Predictive, Trace_ELBO, init_to_value
from numpyro.infer.autoguide import AutoDelta, AutoMultivariateNormal, AutoNormal

#: SVI guides by name: mean-field normal, full-covariance normal, and MAP (one point).
#: ``fit_svi`` defaults to "normal", ``transfer`` to "mvn" (their docstrings say why).
GUIDES = {"normal": AutoNormal, "mvn": AutoMultivariateNormal, "delta": AutoDelta}


def check_guide(guide: str) -> None:
    """Raise a ValueError naming ``guide`` unless it is a key of :data:`GUIDES`."""
    if guide not in GUIDES:
        raise ValueError(f"guide: expected one of {tuple(GUIDES)}, got {guide!r}")


#: The default optax learning rate of every SVI fit (fit_svi, transfer, learn_population).
LEARNING_RATE = 0.02


@functools.lru_cache(maxsize=8)
def default_optimizer(learning_rate: float = LEARNING_RATE) -> optax.GradientTransformation:
    """Adam with global-norm clipping (10): robust on the first, steep steps.

    Cached, so that equal learning rates give the same object and share compiled programs.
    """
    return optax.chain(optax.clip_by_global_norm(10.0), optax.adam(learning_rate))


class SVIParts(NamedTuple):
    """The compiled pieces of one model's SVI for one set of argument shapes.

    Attributes:
        init: jitted ``init(key, *args) -> state``.
        run_chunk: jitted ``run_chunk(state, *args) -> (state, losses)``, ``chunk`` steps.
        draw: jitted ``draw(num_draws, key, params, *args) -> {site: (num_draws, ...)}``
            (``num_draws`` static: one compiled draw per count, the optimiser shared).
        get_params: the guide's parameters of a state.
    """

    init: Callable
    run_chunk: Callable
    draw: Callable
    get_params: Callable


class SVIProgram(NamedTuple):
    """One model's SVI (:func:`svi_program`).

    Attributes:
        parts: ``parts(args) -> SVIParts`` for the shapes of ``args``. An autoguide keeps
            the prototype trace of its first initialisation, traced inside the jitted
            init, so one guide may only ever see one set of shapes: each set gets its own
            guide and compiled pieces (cached). Eager initialisation, the alternative,
            runs the model op by op: on a loaded 2-core machine it took 29 s of the 51 s
            of a first two-tissue ``learn_population`` call, which took 22 s in all with
            the jitted init.
        chunk: steps per chunk.
        guide: the guide's name (:data:`GUIDES`).
    """

    parts: Callable
    chunk: int
    guide: str


def _shapes(args) -> tuple:
    return tuple((tuple(np.shape(a)), str(jax.numpy.result_type(a)))
                 for a in jax.tree.leaves(args))


def svi_program(
    model: Callable,
    *,
    guide: str,
    init_values: dict,
    optimizer: optax.GradientTransformation,
    chunk: int,
    sites: Sequence[str],
) -> SVIProgram:
    """Build the SVI program of ``model``: guide at ``init_values``, Trace_ELBO, optax.

    Not cached here (the model is a closure): callers cache on their model's structure,
    so that both directions and repeated fits reuse one compiled program.

    Args:
        model: the NumPyro model, called with the positional ``args`` of :func:`run_svi`.
        guide: a key of :data:`GUIDES`; "delta" draws one point (the MAP).
        init_values: the latent sites' starting values (``init_to_value``).
        optimizer: an optax ``GradientTransformation``.
        chunk: optimiser steps per jitted chunk (the stop rule's window).
        sites: the sites ``draw`` returns (latent or deterministic).
    """
    check_guide(guide)

    @functools.lru_cache(maxsize=8)
    def compiled(shapes: tuple) -> SVIParts:
        g = GUIDES[guide](model, init_loc_fn=init_to_value(values=init_values))
        svi = SVI(model, g, optimizer, Trace_ELBO())

        @jax.jit
        def run_chunk(state, *args):
            return jax.lax.scan(lambda s, _: svi.update(s, *args), state, None, length=chunk)

        @functools.partial(jax.jit, static_argnums=0)
        def draw(num_draws, key, params, *args):
            pred = Predictive(model, guide=g, params=params, num_samples=num_draws,
                              return_sites=list(sites))
            return pred(key, *args)

        return SVIParts(jax.jit(svi.init), run_chunk, draw, svi.get_params)

    return SVIProgram(lambda args: compiled(_shapes(args)), int(chunk), guide)


def chunk_converged(means: Sequence[float], ses: Sequence[float], n_obs: int,
                    tol: float, lag: int = 2) -> bool:
    """The stop rule (module docstring) on the chunk-mean losses so far.

    Args:
        means: mean loss (nats) of each chunk run, in order.
        ses: standard error of each chunk mean (nats).
        n_obs: observations the loss sums over.
        tol: the fixed tolerance, nats per observation and chunk.
        lag: chunks between the two means compared.

    Returns:
        True when the decrease from ``means[-1 - lag]`` to ``means[-1]`` is below
        ``lag * tol * n_obs`` or below twice the standard error of that difference.
    """
    if len(means) <= lag:
        return False
    decrease = means[-1 - lag] - means[-1]
    noise = 2.0 * float(np.hypot(ses[-1], ses[-1 - lag]))
    return bool(decrease < max(lag * tol * n_obs, noise))


class _Progress:
    """A tqdm bar when asked for, else nothing."""

    def __init__(self, show: bool, total: int, desc: str):
        self.bar = None
        if show:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, leave=False)

    def update(self, steps: int, loss_per_obs: float) -> None:
        if self.bar is not None:
            self.bar.update(steps)
            self.bar.set_postfix(loss_per_obs=f"{loss_per_obs:.4f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_svi(
    program: SVIProgram,
    args: tuple,
    key: jax.Array,
    config,
    *,
    n_obs: int,
    progress: bool = False,
    label: str = "SVI",
) -> tuple[dict[str, np.ndarray], dict]:
    """Optimise until :func:`chunk_converged` or ``config.max_steps``; draw from the guide.

    Args:
        program: from :func:`svi_program`.
        args: the model's positional arguments (arrays).
        key: PRNG key (split for the init and the draws).
        config: the fit's settings (:class:`fitting.config.SVIConfig`): its ``max_steps``
            (whole chunks of the program's: ``ceil(max_steps / chunk)`` of them), ``tol``
            (the stop rule's fixed part, nats per observation) and ``num_draws``
            (posterior draws returned; one with the "delta" guide: its point).
        n_obs: observations the loss sums over (padding excluded).
        progress: show a tqdm bar.
        label: names the fit in the bar and in errors.

    Returns:
        (draws, info): ``{site: float64 array (num_draws, ...)}``; info with ``guide``,
        ``steps``, ``converged``, ``loss_per_obs_by_chunk``, ``chunk``, ``n_obs``.

    Raises:
        FloatingPointError: the loss became NaN or infinite.
    """
    max_steps, tol = config.max_steps, config.tol
    k_init, k_draw = jax.random.split(key)
    parts = program.parts(args)
    state = parts.init(k_init, *args)
    means, ses, steps, converged = [], [], 0, False
    bar = _Progress(progress, max_steps, label)
    try:
        while steps < max_steps:
            state, losses = parts.run_chunk(state, *args)
            steps += program.chunk
            losses = np.asarray(losses, np.float64)
            m = float(np.mean(losses))
            if not np.isfinite(m):
                raise FloatingPointError(
                    f"{label}: the loss became {m} after {steps} steps; lower learning_rate"
                )
            means.append(m)
            ses.append(float(np.std(losses)) / np.sqrt(losses.size))
            bar.update(program.chunk, m / n_obs)
            if chunk_converged(means, ses, n_obs, tol):
                converged = True
                break
    finally:
        bar.close()
    n_keep = 1 if program.guide == "delta" else config.num_draws
    out = parts.draw(n_keep, k_draw, parts.get_params(state), *args)
    draws = {k: np.asarray(v, np.float64) for k, v in out.items()}
    info = {"guide": program.guide, "steps": steps, "converged": converged,
            "loss_per_obs_by_chunk": [float(v / n_obs) for v in means],
            "chunk": program.chunk, "n_obs": int(n_obs)}
    return draws, info


def nuts_sampler(
    model: Callable,
    config,
    *,
    dense_mass: bool = False,
    adapt_mass: bool = True,
    init_values: dict | None = None,
    progress: bool = False,
) -> MCMC:
    """NumPyro's NUTS on ``model`` in an ``MCMC`` with ``jit_model_args=True`` (data enter
    as arguments, so a cached sampler serves every data set of one shape).

    Args:
        model: the NumPyro model.
        config: the sampler's settings (:class:`fitting.config.NUTSConfig`: warm-up, draws,
            chains and their method, target acceptance, tree-depth cap).
        dense_mass: a dense mass matrix; adapt_mass: adapt it in warm-up.
        init_values: chain starts of the latent sites (``init_to_value``), unless
            :func:`run_nuts` is given ``init_params``; default NumPyro's.
        progress: NumPyro's progress bar.
    """
    kw = {} if init_values is None else {"init_strategy": init_to_value(values=init_values)}
    kernel = NUTS(model, target_accept_prob=float(config.target_accept),
                  max_tree_depth=int(config.max_tree_depth), dense_mass=bool(dense_mass),
                  adapt_mass_matrix=bool(adapt_mass), **kw)
    return MCMC(kernel, num_warmup=config.num_warmup, num_samples=config.num_samples,
                num_chains=config.num_chains, chain_method=config.chain_method,
                progress_bar=bool(progress), jit_model_args=True)


class NUTSResult(NamedTuple):
    """What :func:`run_nuts` returns.

    Attributes:
        draws: ``{site: float64 array (chain, draw, ...)}``.
        extra: the extra fields asked for, grouped by chain (numpy arrays).
        info: ``num_warmup``, ``num_samples``, ``num_chains``, ``divergences`` and
            ``mean_leapfrog_steps``.
    """

    draws: dict
    extra: dict
    info: dict


def run_nuts(
    mcmc: MCMC,
    args: tuple,
    key: jax.Array,
    *,
    sites: Sequence[str],
    init_params: dict | None = None,
    extra_fields: Sequence[str] = (),
) -> NUTSResult:
    """Run a sampler of :func:`nuts_sampler` on ``args``; keep ``sites``.

    Args:
        mcmc: the sampler.
        args: the model's positional arguments.
        key: PRNG key.
        sites: the sites kept (latent or deterministic).
        init_params: chain starts in the sampler's unconstrained space, shape
            (num_chains, ...) per site (without the chain axis for one chain).
        extra_fields: further ``MCMC`` extra fields to return (``diverging`` and
            ``num_steps`` are always collected).
    """
    fields = tuple(dict.fromkeys(("diverging", "num_steps", *extra_fields)))
    mcmc.run(key, *args, init_params=init_params, extra_fields=fields)
    samples = mcmc.get_samples(group_by_chain=True)
    draws = {k: np.asarray(samples[k], np.float64) for k in sites if k in samples}
    extra = {k: np.asarray(v) for k, v in mcmc.get_extra_fields(group_by_chain=True).items()}
    info = {"num_warmup": int(mcmc.num_warmup), "num_samples": int(mcmc.num_samples),
            "num_chains": int(mcmc.num_chains),
            "divergences": int(extra["diverging"].sum()),
            "mean_leapfrog_steps": float(np.mean(extra["num_steps"]))}
    return NUTSResult(draws, extra, info)
