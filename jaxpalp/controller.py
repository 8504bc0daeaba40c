"""Algorithm 1 of the paper as pure functions over a PyTree state.

One implementation serves every user: the rig loop calls :meth:`Controller.next_action`
and :meth:`Controller.observe` sweep by sweep (each jitted once per controller
configuration), and :func:`run_episode` runs the same two functions inside
``lax.while_loop`` with a pure sensing function, vmappable over episodes.

Algorithm 1, as implemented (line numbers of the paper):

- 1: P(N) = ``p_nodule`` (0.5), flat P(d).
- 3-9: if P(N) < P_N^th, a lateral sweep at K_detect (``lateral_rule="fixed"``, the
  paper's) or at the stiffness maximising the mutual information I(F_K; N) between its
  prominence and the nodule's presence under the current P(N) and P(d)
  (``lateral_rule="info"``, :func:`jaxpalp.policy.presence_information`); else a
  longitudinal sweep at the stiffness chosen by the rule: ``"min_variance"`` (the
  paper's argmin Var(F_K), Eq. 2), ``"eig"`` (argmax of the mutual information
  I(F_K; d)), ``"fixed"`` (one stiffness, K_detect unless ``fixed_stiffness`` is given:
  the paper's comparison), ``"random"``.
- 14-19: Eq. 3 with the direction's sensor table; IG = KL over {N, not N} after a
  lateral sweep, over D after a longitudinal one (Eq. 4).
- 20-21: the nodule position is updated when the posterior P(N | F) is above P_N^th
  (the paper's text; its line 20 prints the inequality the other way), from the
  coordinates given with the observation (NaN or None: not measured).
- 23: the posterior becomes the prior.
- 24: continue while P(N) > 1 - P_N^th and max P(d) < P_d^th and IG > IG^th, at most
  ``max_sweeps`` sweeps. With ``ambiguous_sweeps = A > 0`` the IG criterion does not end
  an episode whose P(N) is ambiguous, in (1 - P_N^th, P_N^th), for up to A sweeps whose
  IG fell to IG^th there (counted in ``counts``' fifth column, present only then): a weak
  lateral sweep that moved P(N) from 0.5 to 0.6 is followed by another instead of ending
  the episode undecided. A = 0 (default) is the paper's rule.

A rejected observation (NaN prominence, outside every density's support; see
:mod:`jaxpalp.belief`) leaves the belief as it was, is recorded in the history with
``valid = False`` and counted in ``n_rejected``; it counts as a sweep (so
``max_sweeps`` still bounds the loop) but does not reset the stopping rule's IG, which
keeps the last valid sweep's value.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from . import belief as belief_lib
from . import families, policy
from . import site as site_lib
from .belief import Belief
from .grid import Grid
from .sensor import MixtureTable
from .site import SiteEffect

RULES = ("min_variance", "eig", "fixed", "random")
LATERAL_RULES = ("fixed", "info")
LATERAL, LONGITUDINAL = 0, 1


class Thresholds(NamedTuple):
    """Algorithm 1's thresholds (the paper's values by default).

    Attributes:
        p_nodule: P_N^th: lateral sweeps while P(N) is below it; P(N) <= 1 - P_N^th
            stops (no nodule).
        p_depth: P_d^th: stop once max P(d) reaches it.
        info_gain: IG^th (nats): stop once a sweep's KL divergence falls to it.
    """

    p_nodule: float = 0.8
    p_depth: float = 0.7
    info_gain: float = 0.02


class Action(NamedTuple):
    """The next sweep: direction (0 lateral, 1 longitudinal) and stiffness index."""

    direction: Int[Array, ""]
    stiffness_index: Int[Array, ""]


class Result(NamedTuple):
    """The palpation's estimate (Algorithm 1, line 25).

    Attributes:
        p_nodule: P(N).
        p_depth: P(d) on the grid, (n_depth,).
        depth_estimate: sum_d P(d) d in mm (Eq. 5).
        x, y: nodule position estimate (mm); NaN if never localised.
        sweeps: number of sweeps taken.
    """

    p_nodule: Float[Array, ""]
    p_depth: Float[Array, " n_depth"]
    depth_estimate: Float[Array, ""]
    x: Float[Array, ""]
    y: Float[Array, ""]
    sweeps: Int[Array, ""]


class History(NamedTuple):
    """Fixed-size record of every sweep (for Fig. 14-style plots); row i = sweep i.

    Rows past ``sweeps`` hold their initial values (direction -1). A view of the
    state's two packed record arrays (:attr:`ControllerState.history`).
    """

    logit_nodule: Float[Array, " max_sweeps"]
    log_p_depth: Float[Array, "max_sweeps n_depth"]
    direction: Int[Array, " max_sweeps"]
    stiffness_index: Int[Array, " max_sweeps"]
    prominence: Float[Array, " max_sweeps"]
    info_gain: Float[Array, " max_sweeps"]
    valid: Bool[Array, " max_sweeps"]


#: Columns of ``ControllerState.scalars``, ``counts``, ``record`` and ``record_index``.
_IG, _X, _Y = 0, 1, 2
_SWEEPS, _REJECTED, _LOCALISED, _AMBIGUOUS = 0, 1, slice(2, 4), 4
_R_LOGIT, _R_PROMINENCE, _R_IG, _R_DEPTH = 0, 1, 2, 3
_R_DIRECTION, _R_STIFFNESS, _R_VALID = 0, 1, 2


class ControllerState(NamedTuple):
    """Everything Algorithm 1 carries between sweeps, in few arrays.

    A state is the argument and the result of the rig loop's one jitted step, whose cost
    on the host is per array (leaf); so the scalars and the per-sweep record are packed
    (eight leaves, a site effect's included). Read them through the properties:
    ``info_gain``, ``x``, ``y``, ``localised``, ``sweeps``, ``n_rejected`` and
    ``history`` (a :class:`History`), which work on batched states too.

    Attributes:
        belief: P(N) (log-odds), P(d) (log) and P(z | cell) (log).
        scalars: (info_gain, x, y): IG of the last valid sweep (nats; +inf before the
            first), the nodule position estimate (mm), meaningful where ``localised``.
        counts: (sweeps, n_rejected, localised x, localised y) as int32: sweeps taken,
            sweeps whose observation was rejected, whether each coordinate was set (0/1);
            with ``ambiguous_sweeps > 0`` a fifth column, the sweeps the ambiguity waiver
            has let past the IG stop.
        key: PRNG key of the ``"random"`` rule.
        record: per sweep (logit P(N), prominence (N; 0 if not finite), IG (nats),
            log P(d) over the grid...), (max_sweeps, 3 + n_depth).
        record_index: per sweep (direction, stiffness index, valid 0/1), (max_sweeps, 3).
    """

    belief: Belief
    scalars: Float[Array, "3"]
    counts: Int[Array, "4"]
    key: PRNGKeyArray
    record: Float[Array, "max_sweeps n_record"]
    record_index: Int[Array, "max_sweeps 3"]

    @property
    def info_gain(self) -> Float[Array, ""]:
        """IG of the last valid sweep (nats); +inf before the first."""
        return self.scalars[..., _IG]

    @property
    def x(self) -> Float[Array, ""]:
        """Nodule x estimate (mm), meaningful where ``localised[0]``."""
        return self.scalars[..., _X]

    @property
    def y(self) -> Float[Array, ""]:
        """Nodule y estimate (mm), meaningful where ``localised[1]``."""
        return self.scalars[..., _Y]

    @property
    def localised(self) -> Bool[Array, "2"]:
        """Whether (x, y) have been set, each coordinate separately."""
        return self.counts[..., _LOCALISED] > 0

    @property
    def sweeps(self) -> Int[Array, ""]:
        """Sweeps taken."""
        return self.counts[..., _SWEEPS]

    @property
    def n_rejected(self) -> Int[Array, ""]:
        """Sweeps whose observation was rejected."""
        return self.counts[..., _REJECTED]

    @property
    def history(self) -> History:
        """The per-sweep record as a :class:`History`."""
        r, ri = self.record, self.record_index
        return History(
            logit_nodule=r[..., _R_LOGIT],
            log_p_depth=r[..., _R_DEPTH:],
            direction=ri[..., _R_DIRECTION],
            stiffness_index=ri[..., _R_STIFFNESS],
            prominence=r[..., _R_PROMINENCE],
            info_gain=r[..., _R_IG],
            valid=ri[..., _R_VALID] > 0,
        )


class SweepLikelihood(NamedTuple):
    """The sensor tables of both directions, stacked, with each component's log weight
    and log mass folded into one constant: the per-sweep likelihood as one gather and one
    family density (:func:`sweep_log_lik`). Computed once per controller.

    Attributes:
        log_weight: log w - log Z (Z: the family's ``log_mass``), -inf for padding,
            (2, n_stiffness, n_depth + 1, C): lateral, then longitudinal.
        loc, scale: the components' parameters, same shape (padding: 0 and 1).
    """

    log_weight: Float[Array, "2 S n_cell C"]
    loc: Float[Array, "2 S n_cell C"]
    scale: Float[Array, "2 S n_cell C"]


def sweep_likelihood(lateral: MixtureTable, longitudinal: MixtureTable) -> SweepLikelihood:
    """Stack two tables of one family into a :class:`SweepLikelihood` (components padded
    with zero weight to the larger count).

    Raises:
        ValueError: if the two tables' families or leading shapes differ.
    """
    if lateral.family != longitudinal.family:
        raise ValueError(
            f"longitudinal.family: expected the lateral table's {lateral.family!r} to stack "
            f"them, got {longitudinal.family!r}"
        )
    if lateral.weights.shape[:2] != longitudinal.weights.shape[:2]:
        raise ValueError(
            f"longitudinal: expected the lateral table's leading shape "
            f"{tuple(lateral.weights.shape[:2])}, got {tuple(longitudinal.weights.shape[:2])}"
        )
    c = max(lateral.n_components, longitudinal.n_components)
    family = lateral.component_family
    parts = []
    for t in (lateral, longitudinal):
        pad = [(0, 0), (0, 0), (0, c - t.n_components)]
        lw = jnp.log(t.weights) - family.log_mass(t.means, t.scales)
        parts.append((
            jnp.pad(lw, pad, constant_values=-jnp.inf),
            jnp.pad(t.means, pad, constant_values=0.0),
            jnp.pad(t.scales, pad, constant_values=1.0),
        ))
    return SweepLikelihood(*(jnp.stack(p) for p in zip(*parts, strict=True)))


def sweep_log_lik(
    lik: SweepLikelihood, family: str, f: Float[Array, ""], direction: Int[Array, ""],
    stiffness_index: Int[Array, ""],
) -> Float[Array, " n_cell"]:
    """log p_K(F | cell) of one sweep (the direction's table at one stiffness index),
    every cell: :meth:`jaxpalp.MixtureTable.log_prob_at` of that table."""
    d = jnp.clip(direction, 0, 1)
    fam = families.get(family)
    lp = fam.log_prob(f, lik.loc[d, stiffness_index], lik.scale[d, stiffness_index],
                      log_mass=0.0)
    return logsumexp(lik.log_weight[d, stiffness_index] + lp, axis=-1)


@jax.tree_util.register_pytree_node_class
class Controller:
    """Algorithm 1 for one grid and one pair of sensor tables.

    A PyTree: the tables, thresholds and what is computed once from them (the stacked
    likelihood constants, the rules' cell moments or quadratures) are leaves (so a batch of
    thresholds can be vmapped); grid, rules and sizes are static.

    Args:
        grid: depth and stiffness grid.
        lateral: sensor table of lateral sweeps, (n_stiffness, n_depth + 1, C).
        longitudinal: sensor table of longitudinal sweeps, same leading shape.
        thresholds: Algorithm 1's thresholds.
        rule: "min_variance" (the paper's), "eig", "fixed" or "random".
        fixed_stiffness: the stiffness (Nm/rad) of the "fixed" rule; K_detect if None.
        max_sweeps: bound on the number of sweeps (and the history's length).
        p_nodule: prior P(N).
        eig_points: quadrature nodes per stiffness level of the "eig" rule
            (:func:`jaxpalp.policy.eig_quadrature`); None: ``policy.default_nodes``.
        site: the site effect of longitudinal sweeps (:mod:`jaxpalp.site`): their
            likelihoods are marginalised over the error shared by every longitudinal sweep
            of the session on the joint (depth x site effect) grid; None: each sweep's
            likelihood is the calibrated one, independent of the others (the paper's).
            The stiffness rules use the marginal tables either way.
        lateral_rule: stiffness of the lateral sweeps: "fixed" (K_detect, the paper's) or
            "info" (argmax over K of I(F_K; N) under the current belief, on the lateral
            table's cells; ``eig_points`` nodes per level).
        ambiguous_sweeps: while P(N) is in (1 - P_N^th, P_N^th), the IG criterion does
            not stop the episode for up to this many sweeps whose IG fell to IG^th (still
            at most ``max_sweeps``); 0: the paper's stopping rule.

    Raises:
        ValueError: naming the field, for an unknown rule or lateral rule, tables that do
            not match the grid, thresholds outside (0, 1) / negative IG threshold, bad
            sizes, a negative ``ambiguous_sweeps``.
    """

    def __init__(
        self,
        grid: Grid,
        lateral: MixtureTable,
        longitudinal: MixtureTable,
        thresholds: Thresholds = Thresholds(),
        rule: str = "min_variance",
        *,
        fixed_stiffness: float | None = None,
        max_sweeps: int = 30,
        p_nodule: float = 0.5,
        eig_points: int | None = None,
        site: SiteEffect | None = None,
        lateral_rule: str = "fixed",
        ambiguous_sweeps: int = 0,
    ):
        if not isinstance(grid, Grid):
            raise ValueError(f"grid: expected a jaxpalp.Grid, got {type(grid).__name__}")
        if rule not in RULES:
            raise ValueError(f"rule: expected one of {RULES}, got {rule!r}")
        if lateral_rule not in LATERAL_RULES:
            raise ValueError(
                f"lateral_rule: expected one of {LATERAL_RULES}, got {lateral_rule!r}"
            )
        if not (isinstance(ambiguous_sweeps, int | np.integer)
                and not isinstance(ambiguous_sweeps, bool) and ambiguous_sweeps >= 0):
            raise ValueError(
                f"ambiguous_sweeps: expected an integer >= 0, got {ambiguous_sweeps!r}"
            )
        for name, table in (("lateral", lateral), ("longitudinal", longitudinal)):
            if not isinstance(table, MixtureTable):
                raise ValueError(
                    f"{name}: expected a jaxpalp.MixtureTable, got {type(table).__name__}"
                )
            want = (grid.n_stiffness, grid.n_depth + 1)
            if tuple(table.weights.shape[:2]) != want:
                raise ValueError(
                    f"{name}: expected a table of shape {want} + (n_components,) for the "
                    f"grid, got {tuple(table.weights.shape)}"
                )
        th = Thresholds(*(float(v) for v in thresholds))
        if not 0.5 < th.p_nodule < 1.0:
            raise ValueError(
                f"thresholds.p_nodule: expected a value in (0.5, 1), got {th.p_nodule}"
            )
        if not 0.0 < th.p_depth <= 1.0:
            raise ValueError(f"thresholds.p_depth: expected a value in (0, 1], got {th.p_depth}")
        if not th.info_gain >= 0.0:
            raise ValueError(f"thresholds.info_gain: expected >= 0 nats, got {th.info_gain}")
        if int(max_sweeps) < 1:
            raise ValueError(f"max_sweeps: expected >= 1, got {max_sweeps}")
        if not 0.0 < float(p_nodule) < 1.0:
            raise ValueError(f"p_nodule: expected a probability in (0, 1), got {p_nodule}")
        if site is not None:
            if not isinstance(site, SiteEffect):
                raise ValueError(
                    f"site: expected a jaxpalp.site.SiteEffect or None, got "
                    f"{type(site).__name__}"
                )
            if tuple(site.within.weights.shape[:2]) != (grid.n_stiffness, grid.n_depth + 1):
                raise ValueError(
                    f"site.within: expected a table of shape "
                    f"{(grid.n_stiffness, grid.n_depth + 1)} + (n_components,) for the grid, "
                    f"got {tuple(site.within.weights.shape)}"
                )
        if fixed_stiffness is None:
            fixed_index = grid.k_detect_index
        else:
            fixed_index = grid.stiffness_index(grid.check_stiffness(fixed_stiffness))
        self.grid = grid
        self.lateral = lateral
        self.longitudinal = longitudinal
        self.thresholds = th
        self.rule = rule
        self.fixed_index = int(fixed_index)
        self.max_sweeps = int(max_sweeps)
        self.p_nodule = float(p_nodule)
        self.eig = policy.eig_quadrature(longitudinal, eig_points) if rule == "eig" else None
        self.site = site
        self.moments = policy.cell_moments(longitudinal) if rule == "min_variance" else None
        self.lik = (sweep_likelihood(lateral, longitudinal)
                    if lateral.family == longitudinal.family else None)
        self.lateral_rule = lateral_rule
        self.ambiguous_sweeps = int(ambiguous_sweeps)
        self.lateral_quad = (policy.eig_quadrature(lateral, eig_points, presence=True)
                             if lateral_rule == "info" else None)

    # -- PyTree ------------------------------------------------------------------------

    def tree_flatten(self):
        children = (self.lateral, self.longitudinal, self.thresholds, self.eig, self.site,
                    self.moments, self.lik, self.lateral_quad)
        aux = (self.grid, self.rule, self.fixed_index, self.max_sweeps, self.p_nodule,
               self.lateral_rule, self.ambiguous_sweeps)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        (obj.lateral, obj.longitudinal, obj.thresholds, obj.eig, obj.site, obj.moments,
         obj.lik, obj.lateral_quad) = children
        (obj.grid, obj.rule, obj.fixed_index, obj.max_sweeps, obj.p_nodule,
         obj.lateral_rule, obj.ambiguous_sweeps) = aux
        return obj

    # -- Algorithm 1 -------------------------------------------------------------------

    def init(self, key: PRNGKeyArray | None = None) -> ControllerState:
        """The state before the first sweep (Algorithm 1, line 1)."""
        key = jax.random.key(0) if key is None else key
        return _init(self, key)

    def next_action(self, state: ControllerState) -> Action:
        """The next sweep's direction and stiffness (Algorithm 1, lines 3-9)."""
        own = _own_program(self, "next_action")
        return _next_action_jit(self, state) if own is None else own(state)

    def observe(
        self,
        state: ControllerState,
        action: Action,
        prominence: float | Float[Array, ""],
        x: float | None = None,
        y: float | None = None,
    ) -> ControllerState:
        """Update with one sweep's prominence F (N) and nodule coordinates (mm).

        Algorithm 1, lines 14-23. ``x`` / ``y`` are the coordinates measured at the
        force peak (tactile x_n and probe y_n of a lateral sweep; None or NaN if the
        sweep did not measure them).
        """
        nan = jnp.nan
        x, y = nan if x is None else x, nan if y is None else y
        own = _own_program(self, "observe")
        if own is None:
            return _observe_jit(self, state, action, prominence, x, y)
        return own(state, action, prominence, x, y)

    def step(
        self,
        state: ControllerState,
        action: Action,
        prominence: float | Float[Array, ""],
        x: float | None = None,
        y: float | None = None,
        *,
        donate: bool = False,
    ) -> tuple[ControllerState, Action, Bool[Array, ""]]:
        """``observe``, then ``next_action`` and ``should_continue``, in one jitted call.

        The rig loop's per-sweep step (recording's features in, next action out) with a
        single dispatch; the same functions as :meth:`observe` / :meth:`next_action`.
        ``donate=True`` hands ``state``'s buffers to the new state (the caller must not use
        ``state`` again; the rig runner does this); the backend may decline them
        (:func:`_donating_step`).

        Like :meth:`observe` and :meth:`next_action`, the call runs this controller's own
        compiled program, its tables closed over (:func:`_own_program`): the call passes
        the state, the action and the features, not the controller's leaves.
        """
        nan = jnp.nan
        x, y = nan if x is None else x, nan if y is None else y
        own = _own_program(self, "donating_step" if donate else "step")
        if own is None:
            step = _donating_step if donate else _step_jit
            return step(self, state, action, prominence, x, y)
        if donate:
            return _quiet_donation(own, state, action, prominence, x, y)
        return own(state, action, prominence, x, y)

    def should_continue(self, state: ControllerState) -> Bool[Array, ""]:
        """Algorithm 1, line 24 (always True before the first sweep)."""
        return _should_continue_jit(self, state)

    def result(self, state: ControllerState) -> Result:
        """The estimate: P(N), P(d), depth (Eq. 5), position, sweeps."""
        return _result_jit(self, state)

    def detected(self, state: ControllerState) -> Bool[Array, ""]:
        """Whether P(N) >= P_N^th."""
        return belief_lib.p_nodule(state.belief) >= self.thresholds.p_nodule

    def stiffness(self, action: Action) -> float:
        """The action's stiffness in Nm/rad."""
        return float(self.grid.stiffnesses[int(action.stiffness_index)])


# -- pure functions (jitted once per controller configuration) -----------------------------


def _init(ctrl: Controller, key: PRNGKeyArray) -> ControllerState:
    dtype = ctrl.lateral.means.dtype
    b = belief_lib.init(ctrl.grid.n_depth, ctrl.p_nodule, dtype,
                        None if ctrl.site is None else ctrl.site.log_prior)
    h = ctrl.max_sweeps
    return ControllerState(
        belief=b,
        scalars=jnp.asarray([jnp.inf, 0.0, 0.0], dtype),
        # a fifth column (sweeps the ambiguity waiver has taken) only where it is used
        counts=jnp.zeros((5 if ctrl.ambiguous_sweeps else 4,), jnp.int32),
        key=key,
        record=jnp.zeros((h, _R_DEPTH + ctrl.grid.n_depth), dtype),
        record_index=jnp.tile(jnp.asarray([-1, -1, 0], jnp.int32), (h, 1)),
    )


def _longitudinal_index(ctrl: Controller, state: ControllerState) -> Array:
    if ctrl.rule == "min_variance":
        return policy.min_variance_from_cells(state.belief, *ctrl.moments)
    if ctrl.rule == "eig":
        return policy.max_information_gain(state.belief, ctrl.eig)
    if ctrl.rule == "fixed":
        return policy.fixed(ctrl.fixed_index)
    return policy.random(jax.random.fold_in(state.key, state.sweeps), ctrl.grid.n_stiffness)


def _lateral_index(ctrl: Controller, state: ControllerState) -> Array:
    if ctrl.lateral_rule == "info":
        return policy.max_presence_information(state.belief, ctrl.lateral_quad)
    return jnp.asarray(ctrl.grid.k_detect_index, jnp.int32)


def _next_action(ctrl: Controller, state: ControllerState) -> Action:
    lateral = belief_lib.p_nodule(state.belief) < ctrl.thresholds.p_nodule
    k = jnp.where(lateral, _lateral_index(ctrl, state), _longitudinal_index(ctrl, state))
    direction = jnp.where(lateral, LATERAL, LONGITUDINAL)
    return Action(direction.astype(jnp.int32), k.astype(jnp.int32))


def _sweep_log_lik(ctrl: Controller, f, direction, k) -> Array:
    """log p_K(F | cell) of the sweep's direction (both tables when their families differ)."""
    if ctrl.lik is not None:
        return sweep_log_lik(ctrl.lik, ctrl.lateral.family, f, direction, k)
    return jnp.where(direction == LATERAL, ctrl.lateral.log_prob_at(f, k),
                     ctrl.longitudinal.log_prob_at(f, k))


def _observe_rows(ctrl, state: ControllerState, action: Action, prominence, x, y):
    """Algorithm 1, lines 14-23, without the record: (new state with the old record, the
    sweep's record row, its index row)."""
    dtype = state.belief.log_p_depth.dtype
    f = jnp.asarray(prominence, dtype)
    k = action.stiffness_index
    lateral = action.direction == LATERAL
    # Eq. 3 on the joint (cell, site effect): a lateral sweep's likelihood does not depend
    # on the longitudinal line's site effect (constant over the nodes, which it leaves as
    # they were); without a site model there is one node and this is Eq. 3 as printed.
    if ctrl.site is None:
        log_lik = _sweep_log_lik(ctrl, f, action.direction, k)[:, None]
    else:
        log_lik = jnp.where(lateral, _sweep_log_lik(ctrl, f, LATERAL, k)[:, None],
                            site_lib.log_lik(ctrl.site, f, k))
    if ctrl.site is None:  # one site node: update_site would return it unchanged
        post, info = belief_lib.update(state.belief, log_lik[:, 0])
    else:
        post, info = belief_lib.update_site(state.belief, log_lik)
    ig = jnp.where(lateral, info.kl_nodule, info.kl_depth)
    # lines 20-21: position from this sweep when the posterior P(N|F) exceeds P_N^th
    confident = info.valid & (belief_lib.p_nodule(post) > ctrl.thresholds.p_nodule)
    xy_new = jnp.stack([jnp.asarray(x, dtype), jnp.asarray(y, dtype)])
    take = confident & jnp.isfinite(xy_new)
    xy = jnp.where(take, xy_new, state.scalars[_X:_Y + 1])
    row = jnp.concatenate([
        jnp.stack([post.logit_nodule, jnp.where(jnp.isfinite(f), f, 0.0), ig]).astype(dtype),
        post.log_p_depth,
    ])
    row_index = jnp.stack([action.direction, k, info.valid]).astype(jnp.int32)
    ig_kept = jnp.where(info.valid, ig, state.info_gain)
    added = [jnp.stack([1, (~info.valid).astype(jnp.int32)]), take.astype(jnp.int32)]
    if ctrl.ambiguous_sweeps:  # a sweep after which the IG criterion alone would stop
        waived = (ig_kept <= ctrl.thresholds.info_gain) & _ambiguous(ctrl, post)
        added.append(waived.astype(jnp.int32)[None])
    counts = state.counts + jnp.concatenate(added).astype(jnp.int32)
    counts = counts.at[_LOCALISED].set(jnp.minimum(counts[_LOCALISED], 1))
    new = ControllerState(
        belief=post,
        scalars=jnp.concatenate([ig_kept[None], xy]).astype(dtype),
        counts=counts,
        key=state.key,
        record=state.record,
        record_index=state.record_index,
    )
    return new, row, row_index


def _observe(ctrl, state: ControllerState, action: Action, prominence, x, y) -> ControllerState:
    new, row, row_index = _observe_rows(ctrl, state, action, prominence, x, y)
    i = state.sweeps
    return new._replace(record=state.record.at[i].set(row, mode="drop"),
                        record_index=state.record_index.at[i].set(row_index, mode="drop"))


def _ambiguous(ctrl: Controller, b: Belief) -> Array:
    """Whether P(N) is in (1 - P_N^th, P_N^th): neither detected nor ruled out."""
    p_n = belief_lib.p_nodule(b)
    return (p_n > 1.0 - ctrl.thresholds.p_nodule) & (p_n < ctrl.thresholds.p_nodule)


def _should_continue(ctrl: Controller, state: ControllerState) -> Array:
    th = ctrl.thresholds
    p_n = belief_lib.p_nodule(state.belief)
    max_pd = jnp.max(jnp.exp(state.belief.log_p_depth))
    informative = state.info_gain > th.info_gain
    if ctrl.ambiguous_sweeps:  # up to A sweeps past the IG criterion while P(N) is ambiguous
        informative = informative | (_ambiguous(ctrl, state.belief)
                                     & (state.counts[_AMBIGUOUS] <= ctrl.ambiguous_sweeps))
    go_on = (p_n > 1.0 - th.p_nodule) & (max_pd < th.p_depth) & informative
    return ((state.sweeps == 0) | go_on) & (state.sweeps < ctrl.max_sweeps)


def _result(ctrl: Controller, state: ControllerState) -> Result:
    p_n, p_d = belief_lib.probabilities(state.belief)
    depths = jnp.asarray(ctrl.grid.depths, p_d.dtype)
    return Result(
        p_nodule=p_n,
        p_depth=p_d,
        depth_estimate=belief_lib.depth_estimate(state.belief, depths),
        x=jnp.where(state.localised[0], state.x, jnp.nan),
        y=jnp.where(state.localised[1], state.y, jnp.nan),
        sweeps=state.sweeps,
    )


def _step(ctrl, state, action, prominence, x, y):
    new = _observe(ctrl, state, action, prominence, x, y)
    return new, _next_action(ctrl, new), _should_continue(ctrl, new)


_step_jit = jax.jit(_step)
_donating_step_jit = jax.jit(_step, donate_argnums=(1,))


def _quiet_donation(fn, *args):
    """``fn(*args)`` for a program that donates buffers. A backend that cannot use donated
    buffers (the CPU, for some of them) says so in one UserWarning per compilation; that
    warning, and only it, is silenced here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_DONATION_WARNING, category=UserWarning)
        return fn(*args)


def _donating_step(ctrl, state, action, prominence, x, y):
    """:func:`_step` with ``state``'s buffers donated to the new state (the donation
    warning silenced: :func:`_quiet_donation`)."""
    return _quiet_donation(_donating_step_jit, ctrl, state, action, prominence, x, y)


#: The per-controller programs of :func:`_own_program`: name -> (function, donated args).
_OWN = {"step": (_step, ()), "donating_step": (_step, (0,)),
        "next_action": (_next_action, ()), "observe": (_observe, ())}
#: The call of a controller instance from which :func:`_own_program` gives its own
#: program (the first call for the rig loop's ``step``): a controller called a few times
#: (a test, a notebook cell) shares its configuration's compilation; one used sweep by
#: sweep compiles its own once.
_OWN_AFTER = {"next_action": 8, "observe": 8}


def _own_program(ctrl: Controller, name: str):
    """This controller's own jitted ``name`` (:data:`_OWN`), its leaves closed over, made
    on first use and kept on the instance (``_programs``, not a PyTree leaf); None for a
    controller whose leaves are tracers (one inside a jit or vmap), which takes the shared
    programs (``_step_jit`` ...).

    The shared programs take the controller as an argument, so that every controller of
    one configuration shares one compilation, but each call then passes the controller's
    every leaf (tables, quadrature, moments, stacked likelihood: 14-16 leaves, three of
    them Python floats) besides the state: that is most of a decision's cost on the host.
    The own program is the same function with those leaves as constants of the program
    (the same values and operations: the same results); it compiles once per controller
    instance, from its :data:`_OWN_AFTER`-th call. (Measured on the 2-core CPU:
    docs/results.md, decision latency.)
    """
    programs = ctrl.__dict__.get("_programs")
    if programs is None:
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(ctrl)):
            return None
        programs = ctrl.__dict__["_programs"] = {}
    fn = programs.get(name)
    if fn is None:
        calls = programs[name, "calls"] = programs.get((name, "calls"), 0) + 1
        if calls < _OWN_AFTER.get(name, 1):
            return None
        body, donate = _OWN[name]
        fn = programs[name] = jax.jit(lambda *args, f=body: f(ctrl, *args),
                                      donate_argnums=donate)
    return fn


#: The start of JAX's warning for donated buffers a computation could not reuse.
_DONATION_WARNING = "Some donated buffers were not usable"
_next_action_jit = jax.jit(_next_action)
_observe_jit = jax.jit(_observe)
_should_continue_jit = jax.jit(_should_continue)
_result_jit = jax.jit(_result)

#: Sweeps per iteration of :func:`run_episode`'s loop (each guarded by the stopping rule).
BLOCK = 5

#: A sensing function: (key, action) -> (prominence (N), x (mm), y (mm)); NaN x / y for
#: coordinates the sweep does not measure.
Sense = Callable[[PRNGKeyArray, Action], tuple[Array, Array, Array]]


def take_sweep(ctrl: Controller, state: ControllerState, key: PRNGKeyArray, sense: Sense):
    """One sweep of an episode (Algorithm 1, lines 3-23) without the record: the key split
    into the next one and the sensing's, the action, the sensing, the update. The loop body
    of :func:`run_episode` and of :func:`jaxpalp.batch.run_episodes`.

    Returns:
        (new state with ``state``'s record, next key, the sweep's record row, its index row).
    """
    k_next, k_sense = jax.random.split(key)
    action = _next_action(ctrl, state)
    f, x, y = sense(k_sense, action)
    new, row, row_index = _observe_rows(ctrl, state, action, f, x, y)
    return new, k_next, row, row_index


def run_episode(
    controller: Controller,
    sense: Sense,
    key: PRNGKeyArray,
    state: ControllerState | None = None,
    *,
    sense_sees_state: bool = False,
) -> ControllerState:
    """Run Algorithm 1 to its stop inside ``lax.while_loop``.

    The loop body is the same ``next_action`` / ``observe`` pair the rig loop calls,
    ``BLOCK`` sweeps per iteration, each taken only while Algorithm 1 goes on (line 24),
    so the result is the sweep-by-sweep loop's, bit for bit; the per-sweep record is
    written once per block (a vmapped loop selects its whole carry at every iteration; the
    record is most of it). The state is a loop carry that XLA updates in place, so there is
    no buffer to donate. Pure, so it jits and vmaps over episodes (keys, and whatever
    ``sense`` closes over, such as the hidden nodule depth).

    Args:
        controller: the controller.
        sense: pure sensing function, (key, action) -> (prominence, x, y).
        key: PRNG key of the episode (split between the controller and the sensing).
        state: start state (default: ``controller.init``).
        sense_sees_state: call ``sense(key, action, state)`` instead, for sensing that
            needs the controller's state (a simulated rig placing a longitudinal sweep
            through the estimated nodule position, say); its ``history`` holds the
            sweeps before the current block.

    Returns:
        The final controller state; ``controller.result(state)`` gives the estimate.
    """
    k_ctrl, k_loop = jax.random.split(key)
    state = _init(controller, k_ctrl) if state is None else state

    n_rows = state.record.shape[0]

    def body(carry):
        # BLOCK sweeps per iteration, the record written once per block: a vmapped loop
        # selects its whole carry at every iteration, and the record is most of it
        st, k = carry
        record, record_index = st.record, st.record_index

        def sweep(inner, _):
            # one sweep if Algorithm 1 goes on (line 24), else nothing; the record row is
            # handed out (index n_rows, dropped, for no sweep)
            small, k = inner
            st = ControllerState(*small, record, record_index)
            go = _should_continue(controller, st)
            see = ((lambda kk, a: sense(kk, a, st)) if sense_sees_state else sense)
            new, k_next, row, row_index = take_sweep(controller, st, k, see)
            inner = jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b),
                                           (tuple(new[:4]), k_next), inner)
            return inner, (jnp.where(go, st.sweeps, n_rows), row, row_index)

        (small, k), (i, rows, row_index) = jax.lax.scan(sweep, (tuple(st[:4]), k),
                                                        length=BLOCK)
        st = ControllerState(*small, record.at[i].set(rows, mode="drop"),
                             record_index.at[i].set(row_index, mode="drop"))
        return st, k

    def cond(carry):
        return _should_continue(controller, carry[0])

    final, _ = jax.lax.while_loop(cond, body, (state, k_loop))
    return final


def table_sense(
    lateral: MixtureTable,
    longitudinal: MixtureTable,
    cell: Int[Array, ""],
    x: float = jnp.nan,
    y: float = jnp.nan,
) -> Sense:
    """A sensing function that samples prominences from sensor tables.

    The prominence-level simulation: F ~ p_K(F | cell) of the action's direction, and the
    given true nodule coordinates (mm) reported when the cell holds a nodule.

    Args:
        lateral, longitudinal: tables to sample from (for example the fitted ones).
        cell: the hidden truth: depth index, or ``n_depth`` for no nodule.
        x, y: the nodule's position (mm) returned with every sweep over a nodule.
    """

    same = (lateral.family == longitudinal.family
            and lateral.weights.shape == longitudinal.weights.shape)

    def sense(key, action):
        lat = action.direction == LATERAL
        if same:  # one draw from the direction's table: the same value, half the work
            k = action.stiffness_index
            w, loc, scale = (jnp.where(lat, a[k, cell], b[k, cell])
                             for a, b in ((lateral.weights, longitudinal.weights),
                                          (lateral.means, longitudinal.means),
                                          (lateral.scales, longitudinal.scales)))
            # MixtureTable.sample's draw on the selected cell (the same keys, the same F)
            k_comp, k_draw = jax.random.split(key)
            c = jax.random.categorical(k_comp, jnp.log(w))
            f = lateral.component_family.sample(k_draw, loc[c], scale[c])
        else:
            f_lat = lateral.sample(key, action.stiffness_index, cell)
            f_long = longitudinal.sample(key, action.stiffness_index, cell)
            f = jnp.where(lat, f_lat, f_long)
        has = cell < lateral.n_depth
        return f, jnp.where(has, x, jnp.nan), jnp.where(has, y, jnp.nan)

    return sense
