"""Synthetic sweeps with a known baseline and a known peak, for the signal tests.

``make_sweep`` builds the four periods of paper Fig. 4 at the rig's rates: approach and
indentation (P1-P2), the sweep (P3: acceleration ramp, 30 mm/s, deceleration) and a hold
with relaxation (P4). Within P3 the force is

    F(t) = B(t) + h exp(-(s(t) - s_n)^2 / (2 sigma^2)) + stick-slip + sensor noise,

with the known baseline B (sudden drop at the start of P3, SLS relaxation with 2.3 s time
constant, linear drift), the known peak height h where the probe passes the nodule at
s_n along the sweep axis, a stick-slip oscillation near 22 Hz with a wandering amplitude,
and white sensor noise. Taxels respond with a Gaussian pressure bump centred on the
nodule's offset in the probe frame, on top of their own drifting baselines.
"""

from __future__ import annotations

import numpy as np

from jaxpalp.recording import DEFAULT_TAXEL_POSITIONS_MM, SweepRecording


def make_sweep(
    seed: int = 0,
    *,
    direction: str = "lateral",
    height_n: float = 0.5,
    nodule_offset_mm: float = 0.0,
    nodule_at_mm: float = 55.0,
    noise_n: float = 0.02,
    stick_slip_n: float = 0.05,
    duration_s: float | None = None,
    pre_s: float = 1.5,
    post_s: float = 1.0,
    t0: float = 0.0,
    tactile: bool = True,
):
    """A SweepRecording plus the truth: (recording, dict(prominence, x_n, y_n, t_peak))."""
    rng = np.random.default_rng(seed)
    speed, length = 30.0, 120.0
    sweep_s = length / speed
    total = pre_s + sweep_s + post_s if duration_s is None else duration_s
    ft = np.arange(int(round(total * 10_000))) / 10_000.0
    pt = np.arange(int(round(total * 50))) / 50.0
    tt = np.arange(int(round(total * 20))) / 20.0

    def axis_pos(t):
        """Along-axis position (mm): 0.1 s linear velocity ramps at both ends of the sweep."""
        ramp = 0.1
        # integrate the velocity profile numerically on a fine grid
        fine = np.linspace(0.0, total, 200_001)
        sf = np.clip(fine - pre_s, 0.0, None)
        vf = speed * np.clip(sf / ramp, 0, 1) * np.clip((sweep_s + ramp - sf) / ramp, 0, 1)
        pos = np.concatenate([[0.0], np.cumsum(0.5 * (vf[1:] + vf[:-1]) * np.diff(fine))])
        return np.interp(t, fine, pos)

    other = 10.0  # the fixed coordinate (mm)
    s_f = axis_pos(ft)
    base_level = 2.0 if direction == "lateral" else 0.3
    ts = pre_s
    # P1-P2: force rises as the probe indents; P3: drop, relaxation, drift; P4: relaxation.
    indent = base_level * np.clip(ft / ts, 0.0, 1.0) ** 2
    drop = -0.15 * base_level / (1.0 + np.exp(-(ft - ts - 0.03) / 0.01))
    relax = -0.1 * base_level * (1.0 - np.exp(-np.clip(ft - ts, 0.0, None) / 2.3))
    drift = 0.02 * base_level * np.clip(ft - ts, 0.0, None)
    baseline = indent + drop + relax + drift
    sigma = 6.0
    bump = height_n * np.exp(-0.5 * ((s_f - nodule_at_mm) / sigma) ** 2)
    amp = stick_slip_n * (1.0 + 0.3 * np.sin(2 * np.pi * 0.7 * ft + rng.uniform(0, 6)))
    phase = 2 * np.pi * np.cumsum(22.0 + 2.0 * np.sin(2 * np.pi * 0.3 * ft)) / 10_000.0
    osc = amp * np.sin(phase + rng.uniform(0, 6)) * (ft > ts)
    force = baseline + bump + osc + noise_n * rng.standard_normal(ft.size)

    s_p = axis_pos(pt)
    if direction == "lateral":
        x = other + 0.005 * rng.standard_normal(pt.size)
        y = s_p + 0.005 * rng.standard_normal(pt.size)
    else:
        x = s_p + 0.005 * rng.standard_normal(pt.size)
        y = other + 0.005 * rng.standard_normal(pt.size)
    kw = dict(direction=direction, stiffness=0.68, force_time=t0 + ft, force=force,
              position_time=t0 + pt, x=x, y=y, indentation=np.full(ft.size, 25.0))
    i_true = int(np.argmin(np.abs(s_f - nodule_at_mm)))
    truth = {"prominence": height_n, "t_peak": t0 + ft[i_true]}
    if direction == "lateral":
        truth.update(x_n=other + nodule_offset_mm, y_n=nodule_at_mm)
    else:
        truth.update(x_n=nodule_at_mm, y_n=other)
    if tactile:
        s_t = axis_pos(tt)
        taxels = DEFAULT_TAXEL_POSITIONS_MM
        # nodule in the probe frame: across-axis offset, along-axis from the probe motion
        along = nodule_at_mm - s_t
        if direction == "lateral":
            rel = np.stack([np.full(tt.size, nodule_offset_mm), along], 1)
        else:
            rel = np.stack([along, np.full(tt.size, nodule_offset_mm)], 1)
        d2 = ((taxels[None, :, :] - rel[:, None, :]) ** 2).sum(-1)
        press = 0.4 * np.exp(-0.5 * d2 / 5.0**2) * (tt[:, None] > ts)
        tbase = 0.2 + 0.02 * rng.standard_normal(7)[None, :] + 0.01 * tt[:, None]
        tac = tbase + press + 0.003 * rng.standard_normal((tt.size, 7))
        kw.update(tactile_time=t0 + tt, tactile=tac)
    return kw, truth


def recording(seed=0, **kw):
    arrays, truth = make_sweep(seed, **kw)
    return SweepRecording.from_arrays(**arrays), truth


def test_generator_puts_the_peak_where_it_says():
    arrays, truth = make_sweep(0, noise_n=0.0, stick_slip_n=0.0)
    y = np.interp(truth["t_peak"], arrays["position_time"], arrays["y"])
    assert abs(y - truth["y_n"]) < 0.2
