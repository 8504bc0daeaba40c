"""A survey of one area, step by step: plan a sweep, take its recording, update the
belief; and the stopping rule.

:class:`Surveyor` holds the host side of a survey (the belief, the probe's position, the
rig time spent, what was swept) around the jitted pieces (:func:`jaxpalp.survey.belief
.update`, :func:`jaxpalp.survey.planner.plan`). The rig loop (``hw.survey``) and the
simulated evaluation drive it the same way::

    s = Surveyor(lik, area_mm=(0, 100, 0, 80), depth_controller=ctrl)
    while (step := s.next()).line is not None:
        rec = rig.sweep(step.line, step.stiffness,       # any source of recordings,
                        zero_along_mm=step.zero_along_mm)  # its zero found there
        s.observe(step, rec)
    s.result()                                          # nodules, sweeps, rig time, why

With a ``depth_controller`` (:class:`jaxpalp.controller.Controller`), a nodule the area
belief finds (P(nodule) >= P_N^th) gets its depth phase next (:mod:`jaxpalp.survey.depth`:
a localisation line, then the palpation's longitudinal sweeps through its centre, Eq. 3
with the controller's mixture likelihood and site effect, its stiffness rule and stopping
rule); the area belief keeps presence and position, the phase gives the depth, its
interval and the refined centre. Without one, the depth is the area belief's own (the
offset likelihood's P(d) of the nodule's most probable cell).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import DIRECTIONS
from ..signal.peaks import line_profile, window_observation
from . import belief as area
from .depth import DepthStep, NoduleDepth, line_seconds, redetects, zero_point
from .likelihood import OffsetLikelihood, check_offset_likelihood
from .line import Line
from .planner import (
    DEFAULT_RIG_TIME,
    DEFAULT_THRESHOLDS,
    Candidates,
    Plan,
    RigTime,
    Thresholds,
    candidates,
    decided,
    line_of,
    plan,
    plan_tables,
)

#: Two lines of one direction whose fixed coordinates are this close (mm) are repeats.
REPEAT_MM = 2.0
#: A line that repeats n earlier ones counts with the power 1 / (1 + REPEAT_DISCOUNT n).
REPEAT_DISCOUNT = 0.5


@functools.lru_cache(maxsize=16)
def _jitted_plan(grid_shape, cell_mm, u0, offset_index, seg_lo, seg_hi, origin, rig):
    """The jitted planner of one area layout (compiled once per layout and process)."""
    arrays = lambda t: {k: np.asarray(v) for k, v in t}  # noqa: E731
    return jax.jit(functools.partial(
        plan, grid_shape=grid_shape, cell_mm=cell_mm, u0_index=u0,
        offset_index=arrays(offset_index), seg_lo=arrays(seg_lo), seg_hi=arrays(seg_hi),
        area_origin_mm=origin, rig=rig))


def stiffness_level(lik: OffsetLikelihood, k_index: int) -> float:
    """Stiffness level ``k_index`` of the likelihood (Nm/rad), rounded to 1e-6 (the float32
    table holds 0.65 as 0.64999998)."""
    return round(float(lik.stiffnesses[k_index]), 6)


class Step(NamedTuple):
    """The next sweep, or why there is none (``line`` None and ``stopped`` set).

    ``phase``: "area" (a planned survey line), "localise" or "depth" (a depth phase's,
    of the found nodule ``nodule``: :mod:`jaxpalp.survey.depth`; a depth sweep's
    ``k_index`` indexes the controller's stiffness levels); ``zero_along_mm``: where along
    the line its 0 mm indentation is found (mm; 0: at its start).
    """

    line: Line | None
    k_index: int
    stiffness: float
    information: float
    seconds: float
    stopped: str | None
    phase: str = "area"
    zero_along_mm: float = 0.0
    nodule: int = -1


class Surveyor:
    """The host side of a survey (see the module docstring).

    Args:
        lik: the offset likelihood (:class:`OffsetLikelihood`).
        area_mm: (x0, x1, y0, y1) of the area (mm).
        cell_mm: cell size (mm); the likelihood's offset grid step must be a multiple.
        expected_nodules: the prior's expected number of nodules in the area.
        thresholds: decisions (:class:`Thresholds`).
        rig: rig-time accounting (:class:`RigTime`).
        budget_s: rig-time budget (s); None: none.
        start_xy_mm: where the probe is at the start (mm).
        max_sweeps: a hard cap on the number of sweeps.
        depth_controller: the controller of the found nodules' depth phases
            (:mod:`jaxpalp.survey.depth`; ``jaxpalp.cli.tables.survey_depth_controller``);
            None: the area belief's depth.
        depth_sweeps: at most this many depth sweeps per nodule.

    Raises:
        ValueError: naming the argument (area, budget, likelihood).
    """

    def __init__(self, lik: OffsetLikelihood, area_mm, *, cell_mm: float = 2.0,
                 expected_nodules: float = 2.0, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 rig: RigTime = DEFAULT_RIG_TIME, budget_s: float | None = None,
                 start_xy_mm=None, max_sweeps: int = 200, depth_controller=None,
                 depth_sweeps: int = 10):
        check_offset_likelihood(lik)
        if budget_s is not None and not (math.isfinite(budget_s) and budget_s > 0):
            raise ValueError(f"budget_s: expected a rig-time budget > 0 s, got {budget_s!r}")
        self.lik = lik
        self.grid = area.area_grid(area_mm, cell_mm)
        step = float(lik.offsets_mm[1] - lik.offsets_mm[0])
        if abs(step - cell_mm) > 1e-6:
            raise ValueError(f"cell_mm: expected the offset grid step {step} mm, got {cell_mm}")
        self.depths = np.asarray(lik.depths_mm, np.float64)
        self.belief = area.init(self.grid, self.depths.size, expected_nodules)
        self.prior_logit = float(self.belief.logit_nodule[0])
        self.th = thresholds
        self.rig = rig
        self.budget_s = budget_s
        self.max_sweeps = int(max_sweeps)
        x0, x1, y0, y1 = self.grid.area_mm
        self.probe_xy = np.asarray(start_xy_mm if start_xy_mm is not None
                                   else (x0, y0 - 40.0), np.float64)
        self.rig_time_s = 0.0
        self.lines: list[tuple[Line, float]] = []
        self.cands: Candidates = candidates(self.grid, np.asarray(lik.reach_mm))
        self.tables = plan_tables(lik)
        u0 = int(round(-float(lik.offsets_mm[0]) / cell_mm))
        as_key = lambda d: tuple((k, tuple(int(v) for v in d[k])) for k in sorted(d))  # noqa: E731
        self._plan = _jitted_plan(self.grid.shape, float(cell_mm), u0,
                                  as_key(self.cands.offset_index), as_key(self.cands.seg_lo),
                                  as_key(self.cands.seg_hi), (x0, y0), rig)
        self.stopped: str | None = None
        self.depth_ctrl = depth_controller
        self.depth_sweeps = int(depth_sweeps)
        self.phases: list[NoduleDepth] = []
        self.zero_xy: tuple[float, float] | None = None  # the last zero detection (mm)

    # ------------------------------------------------------------------------------
    def decided(self):
        """(decided cells (c,), found nodules) under the thresholds."""
        return decided(self.belief, self.grid, self.depths, self.prior_logit, self.th,
                       depth_phase=self.depth_ctrl is not None)

    def _depth_next(self) -> Step | None:
        """The next sweep of a depth phase: the unfinished one, or a new one at a found
        nodule (P >= P_N^th) farther than ``exclusion_mm`` from every phase's centre."""
        while True:
            for i, ph in enumerate(self.phases):
                ds: DepthStep | None = ph.next()
                if ds is not None:
                    secs = line_seconds(self.rig, ds.line, self.probe_xy, ds.zero_along_mm,
                                        self.zero_xy)
                    return Step(ds.line, ds.k_index, ds.stiffness, 0.0, secs, None, ds.kind,
                                ds.zero_along_mm, i)
            _, found = self.decided()
            new = [n for n in found if all(
                math.hypot(n.x_mm - ph.x_est, n.y_mm - ph.y_est) > self.th.exclusion_mm
                for ph in self.phases)]
            if not new:
                return None
            self.phases.append(NoduleDepth(self.depth_ctrl, self.lik, new[0].x_mm,
                                           new[0].y_mm, max_sweeps=self.depth_sweeps))

    def next(self) -> Step:
        """The next sweep: a found nodule's depth phase first (with a depth controller),
        else by information per second; or the reason to stop: "decided" (every cell
        decided, or no line worth IG^th) or "budget"."""
        if self.depth_ctrl is not None:
            st = self._depth_next()
            if st is not None:
                if len(self.lines) >= self.max_sweeps or (
                        self.budget_s is not None
                        and self.rig_time_s + st.seconds > self.budget_s):
                    return self._stop("budget")
                return st
        dec, _ = self.decided()
        if dec.all():
            return self._stop("decided")
        p: Plan = jax.tree.map(np.asarray, self._plan(
            self.belief, self.tables, jnp.asarray(~dec), probe_xy_mm=jnp.asarray(self.probe_xy),
            repeats=self._repeat_counts()))
        if float(p.information) < self.th.ig:
            return self._stop("decided")
        if len(self.lines) >= self.max_sweeps:
            return self._stop("budget")
        if self.budget_s is not None and self.rig_time_s + float(p.seconds) > self.budget_s:
            return self._stop("budget")
        d = DIRECTIONS[int(p.direction)]
        line = line_of(self.grid, d, int(p.j), int(p.lo), int(p.hi))
        k = int(p.k_index)
        return Step(line, k, stiffness_level(self.lik, k), float(p.information),
                    float(p.seconds), None)

    def _repeat_counts(self):
        """Earlier sweeps along each candidate offset, per direction (float32 arrays)."""
        x0, _, y0, _ = self.grid.area_mm
        out = []
        for d, origin in (("lateral", x0), ("longitudinal", y0)):
            off = origin + self.grid.cell_mm * self.cands.offset_index[d]
            n = np.zeros(off.size, np.float32)
            for ln, _k in self.lines:
                if ln.direction == d:
                    n += np.abs(off - ln.offset_mm) <= REPEAT_MM
            out.append(jnp.asarray(REPEAT_DISCOUNT * n))
        return tuple(out)

    def _stop(self, why: str) -> Step:
        self.stopped = why
        return Step(None, -1, math.nan, 0.0, 0.0, why)

    def repeats(self, line: Line) -> int:
        """How many earlier sweeps ran along (nearly) the same line: same direction,
        fixed coordinate within ``REPEAT_MM``, overlapping extent."""
        lo, hi = sorted((line.start_mm, line.start_mm + line.sign * line.length_mm))
        n = 0
        for ln, _k in self.lines:
            a, b = sorted((ln.start_mm, ln.start_mm + ln.sign * ln.length_mm))
            n += (ln.direction == line.direction and abs(ln.offset_mm - line.offset_mm)
                  <= REPEAT_MM and a < hi and lo < b)
        return n

    def evidence(self, line: Line, k_index: int, recording) -> area.SweepEvidence:
        """The window observations of a recorded sweep at every cell; a line that
        repeats n earlier ones counts with the power 1 / (1 + REPEAT_DISCOUNT n): its sweeps
        share the
        surface relief under it, so they are not independent (a conservative stand-in for
        the site effect of :mod:`jaxpalp.site`)."""
        prof = line_profile(recording)
        valid = prof.valid
        across = np.asarray(recording.x if line.direction == "lateral" else recording.y)
        offset = float(np.median(across)) if across.size else line.offset_mm
        u, s = area.line_coordinates(self.grid, line.direction, offset)
        obs = window_observation(prof._replace(valid=valid), jnp.asarray(s, jnp.float32),
                                 float(self.lik.half_window_mm))
        return area.SweepEvidence(
            direction=jnp.asarray(DIRECTIONS.index(line.direction), jnp.int32),
            k_index=jnp.asarray(k_index, jnp.int32), u_mm=jnp.asarray(u, jnp.float32),
            f_n=obs.f_n, delta_mm=obs.delta_mm, covered=obs.covered,
            weight=jnp.asarray(1.0 / (1.0 + REPEAT_DISCOUNT * self.repeats(line)),
                               jnp.float32))

    def observe(self, step: Step, recording, seconds: float | None = None) -> float:
        """Update the belief with a recorded sweep (Eq. 3 at every cell in reach) and
        account its rig time (``seconds``, default the planned one). Returns the sweep's
        information (nats)."""
        kl = 0.0
        if step.phase != "depth":
            ev = self.evidence(step.line, step.k_index, recording)
            self.belief, kl = area.update(self.belief, self.lik, ev)
        if step.phase != "area":
            ph = self.phases[step.nodule]
            ph.observe(DepthStep(step.phase, step.line, step.k_index, step.stiffness,
                                 step.zero_along_mm), recording)
        self.rig_time_s += step.seconds if seconds is None else float(seconds)
        self.lines.append((step.line, step.stiffness))
        self.probe_xy = np.asarray(step.line.end_xy)
        if redetects(step.line, step.zero_along_mm, self.zero_xy):
            self.zero_xy = zero_point(step.line, step.zero_along_mm)
        return float(kl)

    def result(self) -> dict:
        """The survey's answer: nodules (most probable first) with depth, 90 % interval
        and P(nodule); sweeps; rig time; why it stopped."""
        found = area.nodules(self.belief, self.grid, self.depths, report_p=0.5,
                             cluster_mm=self.th.exclusion_mm)
        out = [n._asdict() for n in found]
        if self.depth_ctrl is not None:
            out = self._with_depth(found)
        out.sort(key=lambda n: -n["p_nodule"])
        return {
            "nodules": [{"x_mm": round(n["x_mm"], 2), "y_mm": round(n["y_mm"], 2),
                         "depth_mm": round(n["depth_mm"], 3),
                         "depth_interval_90_mm": [round(v, 3)
                                                  for v in n["depth_interval_90_mm"]],
                         "p_nodule": n["p_nodule"]} for n in out],
            "sweeps": len(self.lines),
            "rig_time_s": round(self.rig_time_s, 2),
            "stopped": self.stopped,
        }

    def _with_depth(self, found) -> list[dict]:
        """The nodules with depth phases (their depth, interval and centre; P(nodule) the
        area belief's, its highest cell within ``exclusion_mm``; none where the phase
        ruled it out), then the area's other nodules (P >= 0.5) with the area's depth."""
        p = np.asarray(jax.nn.sigmoid(self.belief.logit_nodule), np.float64)
        out = []
        for ph in self.phases:
            if ph.ruled_out:
                continue
            e = ph.estimate()
            near = np.hypot(self.grid.cx_mm - ph.x_est, self.grid.cy_mm - ph.y_est) \
                <= self.th.exclusion_mm
            e["p_nodule"] = float(p[near].max()) if near.any() else 0.0
            out.append(e)
        for n in found:
            if all(math.hypot(n.x_mm - ph.x_est, n.y_mm - ph.y_est) > self.th.exclusion_mm
                   for ph in self.phases):
                out.append(n._asdict())
        return out

    def p_map(self) -> np.ndarray:
        """P(nodule) of every cell, (ny, nx)."""
        return np.asarray(jax.nn.sigmoid(self.belief.logit_nodule)).reshape(self.grid.shape)
