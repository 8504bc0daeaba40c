"""The depth phase of a found nodule: the single-region palpation's longitudinal machinery
on lines through the nodule's centre.

The area belief (:mod:`jaxpalp.survey.belief`) finds the nodules and their positions; the
depth of each is measured as ``jaxpalp palpate`` measures one, with a
:class:`jaxpalp.controller.Controller` (with the shipped model: the fitted mixture
likelihood of longitudinal sweeps, its site effect, :mod:`jaxpalp.site`, its peak-width
term, :mod:`jaxpalp.width`, its x offset, :mod:`models.position`, and the "eig" stiffness
rule; built by ``jaxpalp.cli.tables.survey_depth_controller``):

1. *Localisation* (the survey only; a baseline's detection is a lateral peak already):
   one lateral survey line through the estimate, its tip edge at the estimate's x plus
   the offset where the lateral response peaks (:func:`response_offset_mm`), at
   K_detect. Its window maximum near the estimate's y gives the centre's y (the peak's
   position minus the offset model's delta bias) when it stands above the background;
   its window observations update the area belief like any survey sweep's.
2. *Depth*: the palpation's longitudinal sweep (120 mm, 4 mm indentation, 30 mm/s: the
   sweep the mixture tables were calibrated on) centred on the centre (x, y), its 0 mm
   indentation found over the nodule, at the line's middle
   (``ExplorationPlan(longitudinal_zero="nodule")``), repeated. Each sweep is Algorithm
   1's lines 11-23: the prominence F of ``jaxpalp.signal.process`` (where the sweep's
   highest peak lies farther than the window half-width w from the centre, it is another
   nodule's on the same line: F is then the window maximum of the line profile within
   +-w of the centre, the same force above the same ALS baseline at 100 Hz), Eq. 3 on
   the joint (depth x site effect) grid by :meth:`Controller.observe`; the stiffness of the
   controller's longitudinal rule (:func:`jaxpalp.controller.kernel.longitudinal_index`);
   the stop of line 24 (:meth:`Controller.should_continue`: P(N) <= 1 - P_N^th, max P(d)
   >= P_d^th, IG <= IG^th, the controller's ``max_sweeps``), or ``max_sweeps`` of the
   phase. The belief starts from the controller's prior (P(N) = 1/2, flat P(d)), as a
   palpation does.

The nodule's depth and 90 % interval are the phase's P(d); its x is the median of the
depth sweeps' window maxima near the centre (minus the delta bias of longitudinal
sweeps), its y the localisation's. A phase whose P(N) falls to 1 - P_N^th rules the
nodule out, as Algorithm 1 does.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import ZERO_POINTS, ZERO_REDETECT_MM
from ..signal.peaks import line_profile, window_observation
from .belief import depth_interval
from .likelihood import OffsetLikelihood, response_offset_mm
from .line import Line
from .planner import RigTime, lateral_line

#: The palpation's longitudinal sweep (mm): the length the mixture tables were
#: calibrated on (``jaxpalp.recording.SWEEP_DEFAULTS``).
DEPTH_LINE_MM = 120.0
#: Where along the depth line its zero is found (mm): over the nodule, the line's middle.
DEPTH_ZERO_ALONG_MM = ZERO_POINTS["nodule"] * DEPTH_LINE_MM
#: The localisation line's valid profile covers the estimate's y +- this (mm).
LOCALISE_HALF_MM = 15.0
#: A localisation window maximum gives y when it stands this many background sd above
#: the background (the baselines' detection threshold).
LOCALISE_SD = 3.5
#: Stiffness near which the localisation line runs (Nm/rad): the paper's K_detect.
K_LOCALISE = 0.68


def depth_line(x_mm: float, y_mm: float) -> Line:
    """The depth phase's longitudinal line centred on (x, y) (mm): tip edge at y, from
    x + L/2 along -x."""
    return Line("longitudinal", float(y_mm), float(x_mm) + 0.5 * DEPTH_LINE_MM,
                DEPTH_LINE_MM)


def zero_point(line: Line, zero_along_mm: float) -> tuple[float, float]:
    """Where a line's 0 mm indentation is found (x, y) (mm): ``zero_along_mm`` along it
    from its start."""
    (x0, y0), (x1, y1) = line.start_xy, line.end_xy
    a = float(zero_along_mm) / float(line.length_mm)
    return (x0 + a * (x1 - x0), y0 + a * (y1 - y0))


def redetects(line: Line, zero_along_mm: float, last_zero_xy) -> bool:
    """Whether the line's 0 mm indentation is found again: its zero point lies farther than
    ``ZERO_REDETECT_MM`` from the last detection (``last_zero_xy``; None: none yet), the
    rule of ``hw.exploration.ZeroHeight``."""
    if last_zero_xy is None:
        return True
    zx, zy = zero_point(line, zero_along_mm)
    return math.hypot(zx - last_zero_xy[0], zy - last_zero_xy[1]) > ZERO_REDETECT_MM


def line_seconds(rig: RigTime, line: Line, probe_xy, zero_along_mm: float = 0.0,
                 last_zero_xy=None) -> float:
    """Rig time (s) of a line from where the probe is: lift, move, zero detection and the
    sweep (:meth:`RigTime.total_s`); with the zero found ``zero_along_mm`` along the line,
    the probe moves there first, then lifts and moves back to the start. A line whose zero
    point is the last detection's (``last_zero_xy``, :func:`redetects`) finds no zero: lift,
    move to its start and sweep."""
    d = 0 if line.direction == "lateral" else 1
    start = np.asarray(line.start_xy, np.float64)
    move = float(np.hypot(*(start - np.asarray(probe_xy, np.float64))))
    if not redetects(line, zero_along_mm, last_zero_xy):
        return float(rig.lift_s + move / rig.move_speed_mm_s + rig.sweep_s(d, line.length_mm))
    if zero_along_mm <= 0.0:
        return float(rig.total_s(d, line.length_mm, move))
    zp = np.asarray(zero_point(line, zero_along_mm), np.float64)
    move = float(np.hypot(*(zp - np.asarray(probe_xy, np.float64))))
    back = float(np.hypot(*(start - zp)))
    return float(rig.total_s(d, line.length_mm, move) + rig.lift_s
                 + back / rig.move_speed_mm_s)


class DepthStep(NamedTuple):
    """A sweep of a depth phase.

    Attributes:
        kind: "localise" (a lateral survey line at the offset likelihood's stiffness level
            ``k_index``) or "depth" (a longitudinal line at the controller's level
            ``k_index``).
        line: the sweep line.
        k_index: stiffness index (of the offset likelihood or of the controller's grid).
        stiffness: Nm/rad.
        zero_along_mm: where along the line its zero is found (mm).
    """

    kind: str
    line: Line
    k_index: int
    stiffness: float
    zero_along_mm: float


def _action(ctrl, k):
    from ..controller import LONGITUDINAL, Action

    return Action(jnp.asarray(LONGITUDINAL, jnp.int32), jnp.asarray(k, jnp.int32))


@jax.jit
def _next_index(ctrl, state):
    from ..controller.kernel import longitudinal_index

    return longitudinal_index(ctrl, state)


class NoduleDepth:
    """The depth phase of one nodule (module docstring): ``next()`` gives its next sweep
    or None once it has ended, ``observe(step, recording)`` takes the sweep.

    Args:
        ctrl: the controller (:class:`jaxpalp.controller.Controller`) whose grid, tables,
            site effect and rules measure the depth.
        lik: the survey's offset likelihood (the localisation line's stiffness levels,
            window and delta bias).
        x_mm, y_mm: the nodule's estimated centre (mm).
        localise: begin with the localisation line (False: the estimate's y is a lateral
            peak's already, as a baseline's detection).
        max_sweeps: at most this many depth sweeps.
        min_sweeps: at least this many (before line 24 may stop the phase; 1 by default).
    """

    def __init__(self, ctrl, lik: OffsetLikelihood, x_mm: float, y_mm: float, *,
                 localise: bool = True, max_sweeps: int = 10, min_sweeps: int = 1):
        self.ctrl, self.lik = ctrl, lik
        self.x_est, self.y_est = float(x_mm), float(y_mm)
        self.y_mm = self.y_est
        self.localised = not localise
        self.max_sweeps = int(max_sweeps)
        self.min_sweeps = max(int(min_sweeps), 1)
        self.state = ctrl.init()
        self.xs: list[float] = []
        self.n = 0
        self.ended = False

    # ------------------------------------------------------------------------------
    def next(self) -> DepthStep | None:
        """The next sweep, or None once the phase has ended."""
        if self.ended:
            return None
        if not self.localised:
            k = int(np.argmin(np.abs(np.asarray(self.lik.stiffnesses) - K_LOCALISE)))
            u = response_offset_mm(self.lik, k)
            line = lateral_line(self.x_est + u, self.y_est - LOCALISE_HALF_MM,
                                self.y_est + LOCALISE_HALF_MM)
            return DepthStep("localise", line, k, round(float(self.lik.stiffnesses[k]), 6),
                             0.0)
        if self.n >= self.max_sweeps or (self.n >= self.min_sweeps and not bool(
                self.ctrl.should_continue(self.state))):
            self.ended = True
            return None
        k = int(_next_index(self.ctrl, self.state))
        return DepthStep("depth", depth_line(self.x_est, self.y_mm), k,
                         float(self.ctrl.grid.stiffnesses[k]), DEPTH_ZERO_ALONG_MM)

    def observe(self, step: DepthStep, recording) -> None:
        """Take a sweep of :meth:`next`: the localisation's y, or Eq. 3 of a depth sweep."""
        if step.kind == "localise":
            self.localised = True
            y = self._peak(recording, self.y_est, 0)
            if y is not None:
                self.y_mm = y
            return
        from ..signal import process

        feats = process(recording)
        f = float(np.asarray(feats.prominence, np.float32))
        x_n = float(np.asarray(feats.x_n, np.float32))
        width = float(np.asarray(feats.peak_width_mm, np.float32))
        obs = self._window(recording, self.x_est)
        if not abs(x_n - self.x_est) <= float(self.lik.half_window_mm) and bool(obs.covered[0]):
            # the sweep's highest peak is another nodule's (one on the same line, 25-60 mm
            # along it): the prominence of this nodule's own peak, its window maximum (its
            # width is not measured)
            f = float(np.asarray(obs.f_n[0], np.float32))
            x_n = self.x_est + float(obs.delta_mm[0])
            width = math.nan
        if not bool(np.all(np.asarray(getattr(feats, "valid", True)))):
            f = math.nan
        self.observe_depth(step.k_index, f, x_n, self._peak(recording, self.x_est, 1, obs),
                           width)

    def observe_depth(self, k_index: int, prominence: float, x_n: float = math.nan,
                      x_peak_mm: float | None = None, width_mm: float = math.nan) -> None:
        """Eq. 3 of one depth sweep at the controller's stiffness level ``k_index`` with
        prominence F (N; NaN: rejected, as the controller rejects it) and the probe x at
        the peak ``x_n``; ``x_peak_mm``: the centre's x from its window maximum (None: not
        seen); ``width_mm``: the peak's width (used by a controller with a width model)."""
        self.state = self.ctrl.observe(self.state, _action(self.ctrl, k_index),
                                       float(prominence), float(x_n), math.nan,
                                       float(width_mm))
        self.n += 1
        if x_peak_mm is not None:
            self.xs.append(float(x_peak_mm))

    def _window(self, recording, s_est: float):
        """The window observation of a recording at ``s_est`` along its axis (mm)."""
        return window_observation(line_profile(recording), jnp.asarray([s_est], jnp.float32),
                                  float(self.lik.half_window_mm))

    def _peak(self, recording, s_est: float, d: int, obs=None) -> float | None:
        """The centre along a line's axis from its window maximum near ``s_est`` (minus
        the delta bias), or None where the maximum does not stand above the background."""
        lik = self.lik
        obs = self._window(recording, s_est) if obs is None else obs
        k = int(np.argmin(np.abs(np.asarray(lik.stiffnesses) - K_LOCALISE)))
        thr = math.exp(float(lik.bg_mean[d, k]) + LOCALISE_SD * float(lik.bg_sd[d, k])) \
            - float(lik.eps_n)
        if not (bool(obs.covered[0]) and float(obs.f_n[0]) >= thr):
            return None
        return s_est + float(obs.delta_mm[0]) - float(lik.delta_bias_mm[d])

    # ------------------------------------------------------------------------------
    @property
    def ruled_out(self) -> bool:
        """Whether the phase's P(N) fell to 1 - P_N^th (Algorithm 1: no nodule)."""
        return self.n > 0 and self.p_nodule <= 1.0 - float(self.ctrl.thresholds.p_nodule)

    @property
    def p_nodule(self) -> float:
        return float(jax.nn.sigmoid(self.state.belief.logit_nodule))

    def p_depth(self) -> np.ndarray:
        """P(d) on the controller's depth grid."""
        return np.exp(np.asarray(self.state.belief.log_p_depth, np.float64))

    def estimate(self) -> dict:
        """{"x_mm", "y_mm", "depth_mm", "depth_interval_90_mm", "depth_sweeps"}."""
        depths = np.asarray(self.ctrl.grid.depths, np.float64)
        pd = self.p_depth()
        return {"x_mm": float(np.median(self.xs)) if self.xs else self.x_est,
                "y_mm": self.y_mm, "depth_mm": float(pd @ depths / pd.sum()),
                "depth_interval_90_mm": list(depth_interval(pd, depths)),
                "depth_sweeps": self.n}
