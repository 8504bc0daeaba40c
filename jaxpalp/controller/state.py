"""The controller's types: Algorithm 1's thresholds, an action, the estimate, the per-sweep
history and the state it carries between sweeps (packed: few leaves per step).
"""

from __future__ import annotations

from typing import NamedTuple

from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ..belief import Belief

RULES = ("min_variance", "eig", "fixed", "random")
LATERAL_RULES = ("fixed", "info")
#: The detection options ``jaxpalp palpate`` and ``jaxpalp evaluate`` run unless told
#: otherwise (the :class:`~jaxpalp.controller.Controller`'s own defaults are the paper's):
#: each lateral sweep at the stiffness that tells most about the nodule's presence, and one
#: sweep past the information-gain stop while P(N) is ambiguous (docs/evaluation.md, "Weak
#: nodules").
DETECTION_DEFAULTS = {"lateral_rule": "info", "ambiguous_sweeps": 1}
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
    (eight leaves, a site effect's included; a width model's statistics add two). Read
    them through the properties: ``info_gain``, ``x``, ``y``, ``localised``, ``sweeps``,
    ``n_rejected`` and ``history`` (a :class:`History`), which work on batched states too.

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
