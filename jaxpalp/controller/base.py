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

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from .. import belief as belief_lib
from .. import policy
from ..grid import Grid
from ..sensor import MixtureTable
from ..site import SiteEffect
from ..width import WidthEffect
from .compiled import (
    donating_step,
    next_action_jit,
    observe_jit,
    own_program,
    quiet_donation,
    result_jit,
    should_continue_jit,
    step_jit,
)
from .kernel import init_state
from .likelihood import sweep_likelihood
from .state import LATERAL_RULES, RULES, Action, ControllerState, Result, Thresholds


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
        width: the peak-width likelihood of longitudinal sweeps (:mod:`jaxpalp.width`),
            on the site effect's nodes (so it needs ``site``): a longitudinal sweep's
            peak width, passed to :meth:`observe` / :meth:`step`, enters Eq. 3 with its
            prominence; None: the prominence alone. The stiffness rules predict the
            prominence only (what a sweep's width would add is not in their score).
        x_offset: the longitudinal peak's x offset from the nodule (mm) per (stiffness,
            depth) of the grid (``models.position``): a longitudinal sweep's x is taken
            less the offset's expectation under the posterior P(d); None: as measured.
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
        width: WidthEffect | None = None,
        x_offset: Float[Array, "n_stiffness n_depth"] | None = None,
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
        if width is not None:
            _check_width(width, site, grid)
        if x_offset is not None:
            x_offset = jnp.asarray(x_offset, lateral.means.dtype)
            if tuple(x_offset.shape) != (grid.n_stiffness, grid.n_depth) or not bool(
                    jnp.all(jnp.isfinite(x_offset))):
                raise ValueError(f"x_offset: expected finite values of shape "
                                 f"{(grid.n_stiffness, grid.n_depth)} (stiffness, depth), got "
                                 f"{tuple(x_offset.shape)}")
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
        self.width = width
        self.x_offset = x_offset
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
                    self.moments, self.lik, self.lateral_quad, self.width, self.x_offset)
        aux = (self.grid, self.rule, self.fixed_index, self.max_sweeps, self.p_nodule,
               self.lateral_rule, self.ambiguous_sweeps)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        (obj.lateral, obj.longitudinal, obj.thresholds, obj.eig, obj.site, obj.moments,
         obj.lik, obj.lateral_quad, obj.width, obj.x_offset) = children
        (obj.grid, obj.rule, obj.fixed_index, obj.max_sweeps, obj.p_nodule,
         obj.lateral_rule, obj.ambiguous_sweeps) = aux
        return obj

    # -- Algorithm 1 -------------------------------------------------------------------

    def init(self, key: PRNGKeyArray | None = None) -> ControllerState:
        """The state before the first sweep (Algorithm 1, line 1)."""
        key = jax.random.key(0) if key is None else key
        return init_state(self, key)

    def next_action(self, state: ControllerState) -> Action:
        """The next sweep's direction and stiffness (Algorithm 1, lines 3-9)."""
        own = own_program(self, "next_action")
        return next_action_jit(self, state) if own is None else own(state)

    def observe(
        self,
        state: ControllerState,
        action: Action,
        prominence: float | Float[Array, ""],
        x: float | None = None,
        y: float | None = None,
        width: float | None = None,
    ) -> ControllerState:
        """Update with one sweep's prominence F (N) and nodule coordinates (mm).

        Algorithm 1, lines 14-23. ``x`` / ``y`` are the coordinates measured at the
        force peak (tactile x_n and probe y_n of a lateral sweep; None or NaN if the
        sweep did not measure them). ``width``: the peak's width (mm,
        ``SweepFeatures.peak_width_mm``), used with a width model; None or NaN: none.
        """
        nan = jnp.nan
        x, y = nan if x is None else x, nan if y is None else y
        w = nan if width is None else width
        own = own_program(self, "observe")
        if own is None:
            return observe_jit(self, state, action, prominence, x, y, w)
        return own(state, action, prominence, x, y, w)

    def step(
        self,
        state: ControllerState,
        action: Action,
        prominence: float | Float[Array, ""],
        x: float | None = None,
        y: float | None = None,
        width: float | None = None,
        *,
        donate: bool = False,
    ) -> tuple[ControllerState, Action, Bool[Array, ""]]:
        """``observe``, then ``next_action`` and ``should_continue``, in one jitted call.

        The rig loop's per-sweep step (recording's features in, next action out) with a
        single dispatch; the same functions as :meth:`observe` / :meth:`next_action`.
        ``donate=True`` hands ``state``'s buffers to the new state (the caller must not use
        ``state`` again; the rig runner does this); the backend may decline them
        (:func:`donating_step`).

        Like :meth:`observe` and :meth:`next_action`, the call runs this controller's own
        compiled program, its tables closed over (:func:`own_program`): the call passes
        the state, the action and the features, not the controller's leaves.
        """
        nan = jnp.nan
        x, y = nan if x is None else x, nan if y is None else y
        w = nan if width is None else width
        own = own_program(self, "donating_step" if donate else "step")
        if own is None:
            step = donating_step if donate else step_jit
            return step(self, state, action, prominence, x, y, w)
        if donate:
            return quiet_donation(own, state, action, prominence, x, y, w)
        return own(state, action, prominence, x, y, w)

    def should_continue(self, state: ControllerState) -> Bool[Array, ""]:
        """Algorithm 1, line 24 (always True before the first sweep)."""
        return should_continue_jit(self, state)

    def result(self, state: ControllerState) -> Result:
        """The estimate: P(N), P(d), depth (Eq. 5), position, sweeps."""
        return result_jit(self, state)

    def detected(self, state: ControllerState) -> Bool[Array, ""]:
        """Whether P(N) >= P_N^th."""
        return belief_lib.p_nodule(state.belief) >= self.thresholds.p_nodule

    def stiffness(self, action: Action) -> float:
        """The action's stiffness in Nm/rad."""
        return float(self.grid.stiffnesses[int(action.stiffness_index)])


# -- pure functions (jitted once per controller configuration) -----------------------------


def _check_width(width, site, grid: Grid) -> None:
    """A width model's type, its site effect and its shapes on the grid (ValueError)."""
    if not isinstance(width, WidthEffect):
        raise ValueError(f"width: expected a jaxpalp.width.WidthEffect or None, got "
                         f"{type(width).__name__}")
    if site is None:
        raise ValueError("width: the peak-width model lives on the site effect's nodes; "
                         "pass the site effect it was fitted with (site=...)")
    want = (grid.n_stiffness, grid.n_depth + 1)
    for name in ("loc", "slope"):
        if tuple(np.shape(getattr(width, name))) != want:
            raise ValueError(f"width.{name}: expected shape {want} for the grid, got "
                             f"{tuple(np.shape(getattr(width, name)))}")
    if tuple(np.shape(width.within_sd)) != (grid.n_stiffness,):
        raise ValueError(f"width.within_sd: expected shape ({grid.n_stiffness},), got "
                         f"{tuple(np.shape(width.within_sd))}")
    if np.ndim(width.line_sd) not in (0, 1) or np.size(width.line_sd) not in (1, want[1]):
        raise ValueError(f"width.line_sd: expected a scalar or shape ({want[1]},) (one per "
                         f"cell), got {tuple(np.shape(width.line_sd))}")
    vals = np.concatenate([np.ravel(width.within_sd), np.ravel(width.line_sd)])
    if not np.all(np.isfinite(vals) & (vals > 0)):
        raise ValueError("width.within_sd, width.line_sd: expected finite values > 0")
