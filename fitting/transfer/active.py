r"""An active few-shot plan: which labelled sweeps to take first on a described phantom so
that they pin its latent tissue effect fastest.

The zero-shot model of a phantom (:func:`fitting.transfer.zero_shot`) is an equal-weight
mixture over S nodes: node s pairs posterior draw s of the covariate model with a
quasi-random draw z_s of the latent effect, so it carries one value phi_s of the seven
tissue parameters per direction. A candidate sweep x = (direction, condition, stiffness)
has, under node s, the density p_x(F | s) of that node's moved shape
(``models.predictive_table`` of the zero-shot model, one block of components per node).
The plan is the fixed design S of n sweeps that maximises the mutual information
I(F_S; s) between their prominences and the node (the lab runs it as one calibration
plan, so it is not adapted to what the first sweeps show). The directions are
independent a priori (``fitting.transfer.fit_covariate_model`` fits them apart, and
``phi_draws`` draws their latent effects independently): I is the sum over directions,
each with its own nodes.

Greedy, by the chain rule I(F_{S+x}; s) = I(F_S; s) + E_{F_S}[ I(F_x; s | F_S) ], with the
same machinery as the stiffness rule (:mod:`jaxpalp.policy`):

- the inner term is the information gain of one sweep under a belief over the nodes,
  P(s | F_S), by the rule's quadrature: a ``MixtureTable`` whose "depth" cells are the
  nodes (:func:`jaxpalp.policy.eig_quadrature`, :func:`jaxpalp.policy.information_gain`);
  exact up to the quadrature for the first pick (a flat belief);
- the outer expectation is Monte Carlo: M = S r samples, each a true node s_m (every
  node r times) with a fresh prominence F ~ p_x(. | s_m) of every chosen sweep (a
  repeated cell is drawn again); the belief of sample m is the log-sum-exp normalised sum
  of the chosen sweeps' log p_x(F | s'). Every candidate of a step is scored under the
  same beliefs (common random numbers), so their differences carry little noise.

Each step adds the candidate of largest gain. Nodes are a finite set: once the belief of
a direction sits on one node its gains vanish, and when no candidate in either direction
adds :data:`GAIN_FLOOR` nats the remaining sweeps repeat the picks so far in their order
(replicates of the most informative cells, which pin phi further than the nodes resolve).
:func:`plan_information` is the plain Monte-Carlo estimate of I(F_S; s) of any set of
sweeps (the tests check it and the first pick against exact computations).

``tau_floor`` plans as if the latent effect's sd of every tissue parameter were at least
that fraction of its unit (a robust plan: the model's belief that the covariates predict
a parameter almost exactly is not trusted fully; ``jaxpalp transfer --plan`` uses 0.25,
measured in benchmarks/results/transfer_active.md). ``max_repeats`` caps the sweeps per
cell.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float

from jaxpalp import families
from jaxpalp.belief import Belief
from jaxpalp.grid import DIRECTIONS, PAPER_STIFFNESSES, Grid
from jaxpalp.policy import EIGQuadrature, eig_quadrature, information_gain
from jaxpalp.sensor import MixtureTable
from jaxpalp.sim.campaign_io import CONDITION_DEPTHS_MM, CONDITIONS
from models.covariate import COVARIATES
from models.fitted import FittedModel
from models.hierarchical import DEFAULT_POPULATION_SCALE
from models.table import predictive_table

from .covariate import CovariateModel, covariate_model_of, zero_shot

__all__ = ["DEFAULT_NODES", "DEFAULT_REPLICATES", "GAIN_FLOOR", "ActivePlan", "NodeTables",
           "active_plan", "node_tables", "plan_information"]

#: Latent-effect nodes per direction (the zero-shot model's draws): I(F; s) <= log S.
DEFAULT_NODES = 64
#: Monte-Carlo samples per node of the outer expectation (M = S r).
DEFAULT_REPLICATES = 4
#: Below this gain (nats) in every direction the nodes are resolved: the plan repeats.
GAIN_FLOOR = 1e-3


class NodeTables(NamedTuple):
    """Per-node densities of every candidate sweep of one direction.

    Attributes:
        weights, means, scales: (S, K, n_cond, C): node s's mixture at level k and
            condition c (the family's location / scale, as in ``MixtureTable``).
        family: the component family.
        stiffnesses: the K levels (Nm/rad).
        conditions: the condition names (``"none"``: no nodule).
    """

    weights: np.ndarray
    means: np.ndarray
    scales: np.ndarray
    family: str
    stiffnesses: tuple[float, ...]
    conditions: tuple[str, ...]

    @property
    def n_nodes(self) -> int:
        return self.weights.shape[0]

    def candidate_table(self, c: int) -> MixtureTable:
        """A ``MixtureTable`` whose "depth" cells are the nodes, for condition index c:
        (K, S + 1, C), cell s = node s, the last ("no nodule") cell a copy of node 0
        (the information-gain rule reads the nodule cells only)."""
        w, m, s = (np.moveaxis(a[:, :, c], 0, 1) for a in (self.weights, self.means,
                                                            self.scales))
        w, m, s = (np.concatenate([a, a[:, :1]], axis=1) for a in (w, m, s))
        return MixtureTable(jnp.asarray(w), jnp.asarray(m), jnp.asarray(s),
                            family=self.family)


class ActivePlan(NamedTuple):
    """The chosen sweeps, in pick order.

    Attributes:
        cells: (direction, condition, stiffness) of each sweep.
        gains: the estimated information each added (nats; 0 for a repeat).
        information: I(F_S; s) of the plan per direction (nats, :func:`plan_information`
            on the greedy's samples), each at most log S.
        n_nodes: S per direction.
        n_samples: M, the Monte-Carlo samples of the outer expectation.
        resolved_at: the pick after which the nodes were resolved and the plan repeats
            (None: every pick added at least :data:`GAIN_FLOOR`).
    """

    cells: tuple[tuple[str, str, float], ...]
    gains: tuple[float, ...]
    information: dict
    n_nodes: int
    n_samples: int
    resolved_at: int | None

    def counts(self) -> dict[str, int]:
        """Sweeps per direction."""
        return {d: sum(c[0] == d for c in self.cells) for d in DIRECTIONS}


def _check_covariates(covariates, where: str = "covariates") -> None:
    """Refuse covariate names the models do not know (a typo would be ignored silently)."""
    if not isinstance(covariates, dict):
        raise TypeError(f"{where}: expected a dict of covariates, got "
                        f"{type(covariates).__name__}")
    for k, v in covariates.items():
        if k in DIRECTIONS:
            _check_covariates(v, f"{where}.{k}")
        elif k not in COVARIATES:
            raise ValueError(f"{where}.{k}: unknown covariate; expected names from "
                             f"{list(COVARIATES)} (or a direction's dict of them)")


def _as_covariate_model(model) -> CovariateModel:
    if isinstance(model, CovariateModel):
        return model
    if isinstance(model, FittedModel):
        return covariate_model_of(model)  # names the missing covariate block
    raise TypeError(f"model: expected a CovariateModel (or a covariate model's "
                    f"FittedModel), got {type(model).__name__}")


def node_tables(model, covariates: dict, *, stiffnesses=PAPER_STIFFNESSES,
                conditions=CONDITIONS, directions=DIRECTIONS, n_nodes: int = DEFAULT_NODES,
                seed: int = 0, extrapolate: bool = False,
                tau_floor: float = 0.0) -> dict[str, NodeTables]:
    """The per-node densities of every candidate sweep (module docstring).

    Args:
        model: a :class:`fitting.transfer.CovariateModel` (or its file's model).
        covariates: the phantom's, as :func:`fitting.transfer.zero_shot` takes them.
        stiffnesses: candidate levels (Nm/rad), within the model's range.
        conditions: candidate conditions (names of ``CONDITIONS``).
        directions: candidate directions.
        n_nodes: S, the zero-shot model's nodes per direction.
        seed: the nodes' scrambling (``zero_shot``'s).
        extrapolate: ``zero_shot``'s.
        tau_floor: plan as if the latent effect's sd of every tissue parameter were at
            least this fraction of its unit (``models.hierarchical``'s
            ``DEFAULT_POPULATION_SCALE``): a robust plan, which still spends sweeps on
            parameters the model believes the covariates predict well (0: the model's
            own spread).

    Raises:
        ValueError: a model without covariates, an unknown or missing covariate, an
            unknown condition or direction, a level outside the model's range, a
            negative ``tau_floor``.
    """
    cm = _as_covariate_model(model)
    if not (np.isfinite(tau_floor) and float(tau_floor) >= 0):
        raise ValueError(f"tau_floor: expected a fraction >= 0, got {tau_floor!r}")
    if float(tau_floor) > 0:
        unit = np.asarray(DEFAULT_POPULATION_SCALE, np.float64)
        cm = CovariateModel(cm.shape, {d: dataclasses.replace(
            cf, tau=np.maximum(cf.tau, float(tau_floor) * unit)) for d, cf in cm.fits.items()})
    _check_covariates(covariates)
    conds = tuple(conditions)
    bad = [c for c in conds if c not in CONDITIONS]
    if not conds or bad or len(set(conds)) != len(conds):
        raise ValueError(f"conditions: expected distinct names from {CONDITIONS}, got "
                         f"{list(conds)}")
    dirs = tuple(directions)
    bad = [d for d in dirs if d not in cm.fits]
    if not dirs or bad or len(set(dirs)) != len(dirs):
        raise ValueError(f"directions: expected distinct directions of the model "
                         f"{list(cm.fits)}, got {list(dirs)}")
    ks = np.sort(np.asarray(stiffnesses, np.float64).ravel())
    if ks.size == 0 or not np.all(np.isfinite(ks)) or np.any(np.diff(ks) <= 0):
        raise ValueError(f"stiffnesses: expected distinct finite levels, got {ks.tolist()}")
    zs = zero_shot(cm, covariates, n_nodes=int(n_nodes), seed=seed, extrapolate=extrapolate)
    depth = [CONDITION_DEPTHS_MM[CONDITIONS.index(c)] for c in conds if c != "none"]
    grid = Grid(depth or [CONDITION_DEPTHS_MM[0]], ks, k_detect=float(ks[0]),
                stiffness_range=(min(float(ks[0]), 0.65), max(float(ks[-1]), 0.94)))
    cols = [depth.index(CONDITION_DEPTHS_MM[CONDITIONS.index(c)]) if c != "none"
            else len(grid.depths) for c in conds]
    out = {}
    for d in dirs:
        s = zs.fit(d).n_draws
        t = predictive_table(zs, grid, d, n_draws=s)  # (K, cells, S C), draw-major blocks
        k, n_cell, sc = t.weights.shape

        def per_node(a, k=k, n_cell=n_cell, s=s, sc=sc):
            a = np.asarray(a, np.float64).reshape(k, n_cell, s, sc // s)[:, cols]
            return np.moveaxis(a, 2, 0)  # (S, K, n_cond, C)

        w = per_node(t.weights) * s  # each node's own mixture weights (sum to 1)
        out[d] = NodeTables(w / w.sum(-1, keepdims=True), per_node(t.means),
                            per_node(t.scales), t.family, tuple(float(v) for v in ks),
                            conds)
    return out


class _Arrays(NamedTuple):
    """The greedy's inputs, stacked over directions a and candidates x = (k, c)."""

    ratio: Float[Array, "A X n S"]
    mass: Float[Array, "A X n"]
    self_info: Float[Array, "A X S"]
    weights: Float[Array, "A S X C"]
    means: Float[Array, "A S X C"]
    scales: Float[Array, "A S X C"]
    truth: Float[Array, " M"]


def _flat(nt: NodeTables):
    """(S, X, C) arrays of a direction's tables, candidate x = k * n_cond + c."""
    return tuple(jnp.asarray(a).reshape(a.shape[0], -1, a.shape[-1])
                 for a in (nt.weights, nt.means, nt.scales))


def _sweep_loglik(family: str, w, m, s, truth, key) -> Float[Array, "M S"]:
    """log p_x(F_m | s') of a fresh prominence per sample m, drawn from its true node
    ``truth[m]``, under every node s'; ``w``, ``m``, ``s``: one candidate's (S, C)."""
    fam = families.get(family)
    k_comp, k_draw = jax.random.split(key)
    logw = jnp.log(w)
    comp = jax.random.categorical(k_comp, logw[truth], axis=-1)  # (M,)
    f = fam.sample(k_draw, m[truth, comp], s[truth, comp])  # (M,)
    lp = fam.log_prob(f[:, None, None], m[None], s[None])  # (M, S, C)
    return logsumexp(logw[None] + lp, axis=-1)


def _arrays(tables: dict[str, NodeTables], replicates: int, n_quad: int | None) -> _Arrays:
    first = next(iter(tables.values()))
    s = first.n_nodes
    ratio, mass, self_info, flat = [], [], [], []
    for nt in tables.values():
        if nt.n_nodes != s or nt.weights.shape[1:] != first.weights.shape[1:] \
                or nt.family != first.family:
            raise ValueError("tables: expected the same nodes, levels, conditions and "
                             "family in every direction")
        qs = [eig_quadrature(nt.candidate_table(c), n_quad)
              for c in range(len(nt.conditions))]
        # candidate x = k * n_cond + c (the tables' (K, n_cond) order)
        ratio.append(jnp.stack([q.ratio for q in qs], 1).reshape(-1, *qs[0].ratio.shape[1:]))
        mass.append(jnp.stack([q.mass for q in qs], 1).reshape(-1, qs[0].mass.shape[-1]))
        self_info.append(jnp.stack([q.self_info for q in qs], 1).reshape(-1, s))
        flat.append(_flat(nt))
    w, m, sc = (jnp.stack(v) for v in zip(*flat, strict=True))
    return _Arrays(jnp.stack(ratio), jnp.stack(mass), jnp.stack(self_info), w, m, sc,
                   jnp.tile(jnp.arange(s), int(replicates)))


def _gains(arr: _Arrays, cum: Float[Array, "A M S"]) -> Float[Array, "A X"]:
    """E_m[ I(F_x; s | F_S = f_m) ] for every direction's candidates: the rule's
    quadrature (:func:`jaxpalp.policy.information_gain`) under each sample's belief over
    the nodes."""
    log_p = cum - logsumexp(cum, axis=-1, keepdims=True)

    def one(ratio, mass, self_info, lp):  # lp (S,) -> (X,)
        q = EIGQuadrature(ratio=ratio, mass=mass, self_info=self_info, nodes=mass)
        return information_gain(Belief(jnp.zeros(()), lp), q)

    per = jax.vmap(lambda r, m, si, lps: jax.vmap(lambda lp: one(r, m, si, lp))(lps))(
        arr.ratio, arr.mass, arr.self_info, log_p)  # (A, M, X)
    return per.mean(1)


@functools.partial(jax.jit, static_argnames=("n", "family"))
def _greedy(arr: _Arrays, key, n: int, family: str, max_repeats):
    a_n, _, x_n, _ = arr.weights.shape
    m_n, s_n = arr.truth.shape[0], arr.weights.shape[1]

    def step(carry, j):
        cum, used = carry
        g = _gains(arr, cum)
        best = jnp.argmax(jnp.where(used < max_repeats, g, -jnp.inf))
        a, x = best // g.shape[1], best % g.shape[1]
        ll = _sweep_loglik(family, arr.weights[a, :, x], arr.means[a, :, x],
                           arr.scales[a, :, x], arr.truth, jax.random.fold_in(key, j))
        return (cum.at[a].add(ll), used.at[a, x].add(1)), (a, x, g[a, x])

    init = (jnp.zeros((a_n, m_n, s_n)), jnp.zeros((a_n, x_n), jnp.int32))
    _, out = jax.lax.scan(step, init, jnp.arange(n))
    return out


@functools.partial(jax.jit, static_argnames="family")
def _information(w, m, s, xs, truth, key, family: str):
    """Monte-Carlo I(F_S; s) of one direction's sweeps ``xs`` (candidate indices, repeats
    drawn afresh): E_m[log p(F | s_m) - log mean_s' p(F | s')]."""
    def one(j, x):
        return _sweep_loglik(family, w[:, x], m[:, x], s[:, x], truth,
                             jax.random.fold_in(key, j))

    cum = jnp.sum(jax.vmap(one)(jnp.arange(xs.shape[0]), xs), axis=0)  # (M, S)
    own = jnp.take_along_axis(cum, truth[:, None], -1)[:, 0]
    return jnp.mean(own - logsumexp(cum, axis=-1) + jnp.log(cum.shape[-1]))


def plan_information(tables: dict[str, NodeTables], cells, *, key=None,
                     replicates: int = DEFAULT_REPLICATES) -> dict[str, float]:
    """I(F_S; s) per direction (nats) of a set of sweeps, by Monte Carlo: M = S
    ``replicates`` samples, each a true node (every node ``replicates`` times) and a
    prominence of every sweep drawn from it (a repeated cell drawn afresh), the belief
    over the nodes by log-sum-exp.

    Args:
        tables: :func:`node_tables`.
        cells: (direction, condition, stiffness) of each sweep (repeats allowed).
        key: PRNG key of the samples (default ``PRNGKey(0)``).
        replicates: samples per node.
    """
    key = jax.random.PRNGKey(0) if key is None else key
    idx = _indices(tables, cells)
    out = {}
    for a, (d, nt) in enumerate(tables.items()):
        xs = jnp.asarray([x for dd, x in idx if dd == d], jnp.int32)
        if xs.size == 0:
            out[d] = 0.0
            continue
        truth = jnp.tile(jnp.arange(nt.n_nodes), int(replicates))
        w, m, s = _flat(nt)
        out[d] = float(_information(w, m, s, xs, truth, jax.random.fold_in(key, a),
                                    nt.family))
    return out


def _indices(tables, cells) -> list[tuple[str, int]]:
    """(direction, candidate index) of each cell."""
    out = []
    for i, cell in enumerate(cells):
        d, c, k = cell
        if d not in tables:
            raise ValueError(f"cells[{i}]: direction {d!r} is not among the tables' "
                             f"{list(tables)}")
        nt = tables[d]
        if c not in nt.conditions:
            raise ValueError(f"cells[{i}]: condition {c!r} is not among {nt.conditions}")
        kk = np.flatnonzero(np.abs(np.asarray(nt.stiffnesses) - float(k)) < 1e-9)
        if kk.size != 1:
            raise ValueError(f"cells[{i}]: stiffness {k} is not among {nt.stiffnesses}")
        out.append((d, int(kk[0]) * len(nt.conditions) + nt.conditions.index(c)))
    return out


def active_plan(model, covariates: dict, n: int, *, stiffnesses=PAPER_STIFFNESSES,
                conditions=CONDITIONS, directions=DIRECTIONS, n_nodes: int = DEFAULT_NODES,
                replicates: int = DEFAULT_REPLICATES, n_quad: int | None = None,
                max_repeats: int | None = None, seed: int = 0, extrapolate: bool = False,
                tau_floor: float = 0.0,
                tables: dict[str, NodeTables] | None = None) -> ActivePlan:
    """The first ``n`` labelled sweeps that maximise I(F_S; latent tissue effect), greedy
    (module docstring).

    Args:
        model: a :class:`fitting.transfer.CovariateModel` (or its file's model).
        covariates: the phantom's (:func:`fitting.transfer.covariates_from_map`).
        n: sweeps to plan (>= 1).
        stiffnesses, conditions, directions: the candidates (a phantom map offers some
            conditions only: ``jaxpalp.lab.calibration_design.condition_targets``).
        n_nodes: S per direction.
        replicates: Monte-Carlo samples per node (M = S replicates).
        n_quad: nodes per level of the rule's quadrature (default: the rule's).
        max_repeats: sweeps per cell at most (None: no limit; e.g. the trials a cell of a
            simulated campaign holds, when the plan is read from one).
        seed: the nodes' scrambling and the samples' key.
        extrapolate: ``zero_shot``'s.
        tau_floor: :func:`node_tables`'s (a robust plan).
        tables: :func:`node_tables` computed already (the arguments above that build them
            are then ignored).

    Raises:
        ValueError: n < 1, a model without covariates, an unknown or missing covariate,
            a bad candidate axis (named).
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or int(n) < 1:
        raise ValueError(f"n: expected an integer >= 1 sweeps to plan, got {n!r}")
    if int(replicates) < 1:
        raise ValueError(f"replicates: expected >= 1 samples per node, got {replicates}")
    if max_repeats is not None and int(max_repeats) < 1:
        raise ValueError(f"max_repeats: expected >= 1 sweeps per cell, got {max_repeats}")
    if tables is None:
        tables = node_tables(model, covariates, stiffnesses=stiffnesses,
                             conditions=conditions, directions=directions,
                             n_nodes=n_nodes, seed=seed, extrapolate=extrapolate,
                             tau_floor=tau_floor)
    key = jax.random.PRNGKey(int(seed))
    arr = _arrays(tables, int(replicates), n_quad)
    dirs = list(tables)
    first = tables[dirs[0]]
    cap = np.iinfo(np.int32).max if max_repeats is None else int(max_repeats)
    if cap * arr.weights.shape[0] * arr.weights.shape[2] < int(n):
        raise ValueError(f"max_repeats: {max_repeats} per cell leaves fewer than n = {n} "
                         f"sweeps among the candidates")
    a, x, g = (np.asarray(v) for v in _greedy(arr, key, int(n), first.family,
                                              jnp.asarray(cap, jnp.int32)))
    n_c = len(first.conditions)
    cells = [(dirs[int(ai)], first.conditions[int(xi) % n_c],
              first.stiffnesses[int(xi) // n_c]) for ai, xi in zip(a, x, strict=True)]
    gains = [float(v) for v in g]
    resolved = next((j for j, v in enumerate(gains) if v < GAIN_FLOOR), None)
    if resolved is not None:
        if resolved == 0:
            raise ValueError("model: no candidate sweep carries information about the "
                             "latent tissue effect (its spread tau is 0 in every "
                             "direction?); plan a stratified few-shot design instead")
        for j in range(resolved, len(cells)):
            cells[j] = cells[j - resolved]
            gains[j] = 0.0
    info = plan_information(tables, cells, key=jax.random.fold_in(key, 1),
                            replicates=int(replicates))
    return ActivePlan(tuple(cells), tuple(gains), info, first.n_nodes, int(arr.truth.size),
                      resolved)
