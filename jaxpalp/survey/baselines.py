"""Baselines of a survey, with the same likelihood, signal pipeline and rig-time
accounting as :class:`jaxpalp.survey.Surveyor`:

* :func:`raster`: lateral sweeps over the area at the paper's 5 mm pitch, then the
  paper's Algorithm 1 at each detection (the paper's method made to cover an area);
* :func:`gp_level_set`: a Gaussian-process level-set active search in the style of
  ILS-UCB (Garg et al., CASE 2016): a GP over the prominence field, each next lateral line
  by the acquisition beta sigma - |mu - level| summed over the line, until no point of
  the area is ambiguous; then Algorithm 1 at each detection.

A detection is a peak of a lateral sweep (:func:`jaxpalp.signal.peaks.find_peaks`)
above the background's ``detect_sd`` standard deviations; its x is the sweep's tip edge
minus the offset where the lateral response peaks (``response_offset_mm``), its y the
peak's position. :func:`algorithm1` is the paper's loop on that one region: with a depth
controller, the survey's depth phase (:mod:`jaxpalp.survey.depth`, palpate's controller
on longitudinal sweeps through the detection), so that every method's depth is measured
alike; without one, a belief P(N) = 1/2 and flat P(d) (:mod:`jaxpalp.belief`),
longitudinal sweeps through the estimate at the stiffness of largest depth information,
Eq. 3 with the offset likelihood at u = 0, until P(N) < 1 - P_N^th, or the depth is
decided, or ``max_sweeps``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import belief as core_belief
from ..signal.peaks import find_peaks, line_profile
from .belief import depth_interval
from .depth import NoduleDepth, line_seconds, redetects, zero_point
from .likelihood import OffsetLikelihood, cell_log_lik, response_offset_mm
from .line import Line
from .planner import (
    DEFAULT_RIG_TIME,
    DEFAULT_THRESHOLDS,
    LEAD_IN_MM,
    LEAD_OUT_MM,
    RigTime,
    Thresholds,
    lateral_line,
    sweep_length_mm,
)
from .session import stiffness_level

#: ``sweep(line, stiffness, zero_along_mm=0.0) -> SweepRecording``: the rig (simulated or
#: real), its zero found ``zero_along_mm`` along the line.
SweepFn = Callable[..., object]


class _Account:
    """Rig time and sweeps, charged as :class:`RigTime` charges the survey's."""

    def __init__(self, rig: RigTime, start_xy):
        self.rig, self.xy, self.seconds, self.sweeps = rig, np.asarray(start_xy, float), 0.0, 0
        self.zero_xy = None

    def charge(self, line: Line, zero_along_mm: float = 0.0):
        self.seconds += line_seconds(self.rig, line, self.xy, zero_along_mm, self.zero_xy)
        if redetects(line, zero_along_mm, self.zero_xy):
            self.zero_xy = zero_point(line, zero_along_mm)
        self.sweeps += 1
        self.xy = np.asarray(line.end_xy, float)


def detections(lines: list[tuple[Line, object]], lik: OffsetLikelihood, k_index: int, *,
               detect_sd: float = 3.5, merge_mm: float = 20.0) -> list[tuple[float, float, float]]:
    """(x, y, F) of every detection of lateral sweeps, merged within ``merge_mm`` (the
    strongest kept)."""
    thr = math.exp(float(lik.bg_mean[0, k_index]) + detect_sd * float(lik.bg_sd[0, k_index])) \
        - float(lik.eps_n)
    u_star = response_offset_mm(lik, k_index)
    hits = []
    for line, rec in lines:
        pk = find_peaks(line_profile(rec))
        for pos, h, ok in zip(pk.position_mm, pk.height_n, pk.valid, strict=True):
            if ok and h >= thr:
                hits.append((float(line.offset_mm) - u_star, float(pos), float(h)))
    hits.sort(key=lambda t: -t[2])
    out = []
    for h in hits:
        if all(math.hypot(h[0] - o[0], h[1] - o[1]) >= merge_mm for o in out):
            out.append(h)
    return out


def _depth_information(lik: OffsetLikelihood, belief) -> np.ndarray:
    """I(z; d) at u = 0 of a longitudinal sweep per stiffness (Gaussian channel)."""
    i0 = int(np.argmin(np.abs(np.asarray(lik.offsets_mm))))
    pd = np.exp(np.asarray(belief.log_p_depth, np.float64))
    m = np.asarray(lik.z_mean[1, :, :, i0], np.float64)
    s = np.asarray(lik.z_sd[1, :, :, i0], np.float64)
    mean = m @ pd
    var = (m**2 + s**2) @ pd - mean**2
    return 0.5 * np.log(var / np.exp(np.log(s**2) @ pd))


def algorithm1(sweep: SweepFn, lik: OffsetLikelihood, x_mm: float, y_mm: float,
               account: _Account, th: Thresholds = DEFAULT_THRESHOLDS, *, max_sweeps: int = 8,
               half_length_mm: float = 15.0, depth_controller=None,
               depth_sweeps: int = 10) -> dict | None:
    """The paper's Algorithm 1 on the region at (x, y): longitudinal sweeps through it.

    With ``depth_controller``, the survey's depth phase (:class:`jaxpalp.survey.depth
    .NoduleDepth` without its localisation line: the detection's y is a lateral peak's
    already), at most ``depth_sweeps`` sweeps; else longitudinal survey lines with the
    offset likelihood at u = 0, at most ``max_sweeps``.

    Returns:
        {"x_mm", "y_mm", "depth_mm", "depth_interval_90_mm", "p_nodule"}, or None where
        P(N) fell below 1 - P_N^th (no nodule there).
    """
    if depth_controller is not None:
        ph = NoduleDepth(depth_controller, lik, x_mm, y_mm, localise=False,
                         max_sweeps=depth_sweeps)
        while (st := ph.next()) is not None:
            rec = sweep(st.line, st.stiffness, zero_along_mm=st.zero_along_mm)
            account.charge(st.line, st.zero_along_mm)
            ph.observe(st, rec)
        if ph.ruled_out:
            return None
        e = ph.estimate()
        return {k: e[k] for k in ("x_mm", "y_mm", "depth_mm", "depth_interval_90_mm")} | {
            "p_nodule": ph.p_nodule}
    depths = np.asarray(lik.depths_mm, np.float64)
    b = core_belief.init(depths.size, 0.5)
    xs = []
    for _ in range(max_sweeps):
        k = int(np.argmax(_depth_information(lik, b)))
        length = float(sweep_length_mm(np.float64(2 * half_length_mm)))
        extra = length - (2 * half_length_mm + LEAD_IN_MM + LEAD_OUT_MM)
        line = Line("longitudinal", float(y_mm), float(x_mm + half_length_mm + LEAD_IN_MM
                                                      + extra / 2), float(length))
        rec = sweep(line, stiffness_level(lik, k))
        account.charge(line)
        prof = line_profile(rec)
        s = prof.s_mm[prof.valid]
        r = prof.residual_n[prof.valid]
        near = np.abs(s - x_mm) <= float(lik.half_window_mm)
        i = int(np.argmax(np.where(near, r, -np.inf)))
        f, delta = max(float(r[i]), 0.0), float(s[i] - x_mm)
        ll_d, ll_n, _ = cell_log_lik(lik, jnp.asarray(1), jnp.asarray(k), jnp.zeros(1),
                                     jnp.asarray([f]), jnp.asarray([delta]))
        b, _info = core_belief.update(b, jnp.concatenate([ll_d[0], ll_n]))
        xs.append(float(s[i]) - float(lik.delta_bias_mm[1]))
        p_n = float(jax.nn.sigmoid(b.logit_nodule))
        pd = np.exp(np.asarray(b.log_p_depth, np.float64))
        d_est = float(pd @ depths)
        if p_n < 1 - th.p_nodule:
            return None
        if p_n > th.p_nodule and pd[np.abs(depths - d_est) <= th.depth_tolerance_mm + 1e-9
                                   ].sum() >= th.p_depth:
            break
    pd = np.exp(np.asarray(b.log_p_depth, np.float64))
    return {"x_mm": float(np.median(xs)), "y_mm": float(y_mm), "depth_mm": float(pd @ depths),
            "depth_interval_90_mm": list(depth_interval(pd, depths)),
            "p_nodule": float(jax.nn.sigmoid(b.logit_nodule))}


def _finish(sweep, lik, dets, account, th, stopped, depth_controller=None):
    found = [n for n in (algorithm1(sweep, lik, x, y, account, th,
                                    depth_controller=depth_controller) for x, y, _ in dets)
             if n is not None]
    found.sort(key=lambda n: -n["p_nodule"])
    return {"nodules": found, "sweeps": account.sweeps, "rig_time_s": round(account.seconds, 2),
            "stopped": stopped}


def raster(sweep: SweepFn, lik: OffsetLikelihood, area_mm, *, pitch_mm: float = 5.0,
           k_detect: float = 0.68, rig: RigTime = DEFAULT_RIG_TIME,
           th: Thresholds = DEFAULT_THRESHOLDS, start_xy_mm=None,
           depth_controller=None) -> dict:
    """Lateral sweeps at ``pitch_mm`` with tip edges from x0 to x1, then Algorithm 1 at
    each detection (the survey's depth phase with ``depth_controller``). Returns the
    survey's result dict."""
    x0, x1, y0, y1 = (float(v) for v in area_mm)
    k = int(np.argmin(np.abs(np.asarray(lik.stiffnesses) - k_detect)))
    acc = _Account(rig, start_xy_mm if start_xy_mm is not None else (x0, y0 - 40.0))
    lines = []
    for x in np.arange(x0, x1 + 1e-9, pitch_mm):
        line = lateral_line(float(x), y0, y1)
        lines.append((line, sweep(line, stiffness_level(lik, k))))
        acc.charge(line)
    return _finish(sweep, lik, detections(lines, lik, k), acc, th, "raster", depth_controller)


def _gp_posterior(X, y, Q, length_mm, signal_var, noise_var):
    """GP posterior mean and sd (RBF kernel, zero prior mean) at Q."""
    if X.shape[0] == 0:
        return np.zeros(Q.shape[0]), np.full(Q.shape[0], math.sqrt(signal_var))
    def k(a, b):
        d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
        return signal_var * np.exp(-0.5 * d2 / length_mm**2)
    K = k(X, X) + noise_var * np.eye(X.shape[0])
    L = np.linalg.cholesky(K)
    Ks = k(Q, X)
    alpha = np.linalg.solve(L.T, np.linalg.solve(L, y))
    v = np.linalg.solve(L, Ks.T)
    mu = Ks @ alpha
    var = np.maximum(signal_var - (v**2).sum(0), 1e-12)
    return mu, np.sqrt(var)


def gp_level_set(sweep: SweepFn, lik: OffsetLikelihood, area_mm, *, k_detect: float = 0.68,
                 beta: float = 1.96, length_mm: float = 8.0, step_mm: float = 4.0,
                 rig: RigTime = DEFAULT_RIG_TIME, th: Thresholds = DEFAULT_THRESHOLDS,
                 max_sweeps: int = 30, budget_s: float | None = None, start_xy_mm=None,
                 detect_sd: float = 3.5, depth_controller=None) -> dict:
    """ILS-UCB-style level-set search over the prominence field with lateral lines.

    The field is z = log(F + eps) of the lateral profile, placed at (tip edge minus the
    response offset, position along y), sampled every ``step_mm``; the level is the
    detection threshold. The next line maximises the acquisition beta sigma - |mu - level|
    summed over its points (positive parts); the search stops when no point of the area
    has a positive acquisition, or at ``max_sweeps`` / ``budget_s``.
    """
    x0, x1, y0, y1 = (float(v) for v in area_mm)
    k = int(np.argmin(np.abs(np.asarray(lik.stiffnesses) - k_detect)))
    eps = float(lik.eps_n)
    level = float(lik.bg_mean[0, k]) + detect_sd * float(lik.bg_sd[0, k])
    prior_mean = float(lik.bg_mean[0, k])
    u_star = response_offset_mm(lik, k)
    acc = _Account(rig, start_xy_mm if start_xy_mm is not None else (x0, y0 - 40.0))
    gx = np.arange(x0, x1 + 1e-9, step_mm)
    gy = np.arange(y0, y1 + 1e-9, step_mm)
    Q = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2)
    X = np.zeros((0, 2))
    Y = np.zeros(0)
    lines = []
    stopped = "decided"
    signal_var = (level - prior_mean) ** 2
    while True:
        mu, sd = _gp_posterior(X, Y - prior_mean, Q, length_mm, signal_var,
                               float(lik.bg_sd[0, k]) ** 2)
        acq = beta * sd - np.abs(mu + prior_mean - level)
        if not np.any(acq > 0):
            break
        # a line at tip x observes the field at x - u_star
        score = np.array([np.sum(np.maximum(acq[np.isclose(Q[:, 0], x)], 0.0)) for x in gx])
        x_line = float(gx[int(np.argmax(score))]) + u_star
        line = lateral_line(x_line, y0, y1)
        if len(lines) >= max_sweeps or (budget_s is not None and acc.seconds > budget_s):
            stopped = "budget"
            break
        rec = sweep(line, stiffness_level(lik, k))
        acc.charge(line)
        lines.append((line, rec))
        prof = line_profile(rec)
        s = prof.s_mm[prof.valid]
        r = prof.residual_n[prof.valid]
        for yq in gy:
            near = np.abs(s - yq) <= step_mm / 2
            if near.any():
                X = np.vstack([X, [x_line - u_star, yq]])
                Y = np.r_[Y, math.log(max(float(r[near].max()), 0.0) + eps)]
    return _finish(sweep, lik, detections(lines, lik, k, detect_sd=detect_sd), acc, th, stopped,
                   depth_controller)
