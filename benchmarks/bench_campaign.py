"""Benchmark: the paper's full simulated calibration campaign (3,750 raw sweeps), side by
side with the same sweeps through scipy's ODE integrator on a subset.

jaxpalp: ``jaxpalp.sim.campaign`` with features (the signal pipeline), warm (a 750-sweep
campaign of the same batch shape compiles it first; its time is printed); per sweep =
the campaign's wall time / its sweeps.

Reference, per sweep, on ``n_reference`` sweeps of the same campaign design (its
phantom, probe, protocols, sites): the sweeping period P3 (the joint, SLS relaxation
and LuGre bristles: the dynamics the campaign spends its time on) integrated by
``scipy.integrate.solve_ivp`` (LSODA) with a numpy right-hand side (the same equations
as ``jaxpalp.sim.dynamics._dynamic_step``, in continuous time), then the scipy
Savitzky-Golay + pybaselines ALS features (``tests/hw_reference.scipy_features``). The
slow periods P1, P2, P4 and the phantom's tabulated fields come from jaxpalp and are not
timed: the reference does less than a sweep, so the ratio is a lower bound. Printed
beside it: how far the reference's P3 force and prominence are from jaxpalp's (the
integrators differ: semi-implicit Euler at 2.5 kHz against LSODA's adaptive steps).

Constant printed, never asserted: the paper's 2D FE simulation took about 27 h on 16
cores.

Usage: ``.venv/bin/python benchmarks/bench_campaign.py [--trials N] [--reference N]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))

#: The paper's FE simulation time (s), a constant printed beside the figures.
PAPER_FE_S = 27 * 3600.0


def _features():
    from jaxpalp import signal as sig

    if hasattr(sig, "process"):
        return None, "jaxpalp.signal"
    from check_calibration import provisional_features

    return provisional_features, "provisional (scipy savgol + pybaselines asls)"


# ---------------------------------------------------------------------------------------
# The reference: P3 through scipy.integrate.solve_ivp, numpy right-hand side
# ---------------------------------------------------------------------------------------


class _NumpySweep:
    """P3's equations (``jaxpalp.sim.dynamics._dynamic_step``) in continuous time, numpy.

    State (theta rad, omega rad/s, bristle z mm, q = r - ne N): the SLS state r enters
    through q, whose rate needs no derivative of the contact force
    (dq/dt = -(q + ne) / tau - rho q).
    """

    def __init__(self, tables, phantom, probe, protocol):
        from jaxpalp.sim.contact import (
            STOP_SMOOTHING_RAD,
            STOP_STIFFNESS_NM_PER_RAD,
            WINKLER_FACTOR,
            ogden_hardening,
        )

        f = lambda a: np.asarray(a, np.float64)  # noqa: E731
        self.t_rows = f(tables.t_s)
        self.zj, self.surf, self.inv_h, self.tex = (f(tables.zj_mm), f(tables.surf_mm),
                                                    f(tables.inv_h), f(tables.texture))
        edges = f(protocol.segment_edges_mm)
        self.s0, self.s1 = edges[:-1], edges[1:]
        self.length = float(probe.link_length_mm)
        self.width = float(probe.width_mm)
        self.alpha0 = np.deg2rad(float(probe.angle_deg))
        self.theta_max = np.deg2rad(float(probe.angle_deg) - float(probe.stop_angle_deg))
        self.k_stop, self.eps_stop = STOP_STIFFNESS_NM_PER_RAD, STOP_SMOOTHING_RAD
        self.e_eff = WINKLER_FACTOR * 3.0e-3 * float(phantom.shear_modulus_kpa)
        self.g0 = float(ogden_hardening(float(phantom.ogden_alpha)))
        self.beta = float(phantom.energy_factor)
        self.tau = float(phantom.relaxation_time_s)
        self.mu_s = float(phantom.friction)
        self.mu_k = self.mu_s * float(phantom.friction_kinetic_ratio)
        self.vs = float(phantom.stribeck_velocity_mm_s)
        self.sigma0 = 1.0 / float(phantom.presliding_mm)
        self.sigma1 = 1e-5
        self.speed = float(protocol.speed_mm_s)
        self.lateral = protocol.direction == "lateral"
        if self.lateral:
            self.eta = np.sin(np.deg2rad(float(probe.axis_misalignment_deg)))
        else:
            self.eta = 1.0 if protocol.tip_trailing else -1.0
        self.k = float(probe.stiffness)
        self.c = float(probe.damping_nms_per_rad)
        self.inertia = float(probe.inertia_kg_m2)
        self.mass = float(probe.link_mass_kg)

    def inputs(self, t):
        i = np.clip(np.searchsorted(self.t_rows, t, side="right") - 1, 0, self.t_rows.size - 2)
        w = (t - self.t_rows[i]) / (self.t_rows[i + 1] - self.t_rows[i])
        w2 = np.asarray(w)[..., None]
        lerp = lambda a: a[i] + (a[i + 1] - a[i]) * w  # noqa: E731
        lerp2 = lambda a: a[i] + (a[i + 1] - a[i]) * w2  # noqa: E731
        return lerp(self.zj), lerp2(self.surf), lerp2(self.inv_h), lerp(self.tex)

    def contact(self, theta, zj, surf, inv_h):
        """(force N, moment N mm, lever mm, contact length mm): ``contact_force``."""
        alpha = self.alpha0 - theta
        sa = np.maximum(np.sin(alpha), 0.02)[..., None]
        ca = np.cos(alpha)
        a = surf - zj[..., None] + (self.length - self.s0) * sa
        b = surf - zj[..., None] + (self.length - self.s1) * sa

        def jm(m):
            return (np.maximum(a, 0) ** (m + 1) - np.maximum(b, 0) ** (m + 1)) / (m + 1)

        j1, j2, j3, j4 = jm(1), jm(2), jm(3), jm(4)
        i1, i3 = j1 / sa, j3 / sa
        m1 = (self.length - self.s0) * i1 - (a * j1 - j2) / sa**2
        m3 = (self.length - self.s0) * i3 - (a * j3 - j4) / sa**2
        k_f = self.e_eff * inv_h
        g = self.g0 * inv_h**2
        force = self.width * np.sum(k_f * (i1 + g * i3), -1)
        moment = self.width * ca * np.sum(k_f * (m1 + g * m3), -1)
        lever = moment / np.maximum(force, 1e-6)
        clen = np.sum(np.clip(a / sa, 0.0, self.s1 - self.s0), -1)
        return force, moment, lever, clen

    def rates(self, t, y):
        """(dy/dt, wrist force N) at time(s) t and state(s) y = (theta, omega, z, q)."""
        theta, omega, z, q = y
        zj, surf, inv_h, tex = self.inputs(t)
        ne, mom, lever, clen = self.contact(theta, zj, surf, inv_h)
        rho = self.speed / (self.width if self.lateral else np.maximum(clen, 1.0))
        r = q + ne
        n_tot = (1.0 - self.beta) * ne + self.beta * r
        ratio = n_tot / np.maximum(ne, 1e-6)
        alpha = self.alpha0 - theta
        b_arm = lever * np.tan(alpha)
        u = self.speed - self.eta * b_arm * omega
        g = tex * (self.mu_k + (self.mu_s - self.mu_k) * np.exp(-((u / self.vs) ** 2)))
        absu = np.sqrt(u * u + 1e-4)
        zdot = u - self.sigma0 * absu * z / g
        mu_f = self.sigma0 * z + self.sigma1 * zdot
        torque = 1e-3 * (mom * ratio + self.eta * b_arm * mu_f * n_tot)
        stop = self.k_stop * self.eps_stop * np.logaddexp(0.0, (theta - self.theta_max)
                                                          / self.eps_stop)
        acc = (torque - self.k * theta - self.c * omega - stop) / self.inertia
        qdot = -(q + ne) / self.tau - rho * q
        zdd_cm = -(0.5 * self.length) * (np.sin(alpha) * omega**2 - np.cos(alpha) * acc)
        return np.stack([omega, acc, zdot, qdot]), n_tot - self.mass * 1e-3 * zdd_cm

    def solve(self, theta0, r0, ne0, t_eval):
        from scipy.integrate import solve_ivp

        sol = solve_ivp(lambda t, y: self.rates(t, y)[0], (0.0, float(t_eval[-1])),
                        [theta0, 0.0, 0.0, r0 - ne0], method="LSODA", t_eval=t_eval,
                        rtol=1e-6, atol=[1e-7, 1e-4, 1e-7, 1e-6])
        if not sol.success:
            raise RuntimeError(f"solve_ivp: {sol.message}")
        return self.rates(sol.t, sol.y)[1], sol.nfev


def _reference_sweeps(key, n_reference: int, n_trials: int, batch_size: int):
    """The inputs of ``n_reference`` sweeps of the campaign of ``key`` (alternately
    lateral and longitudinal, nodule 4 mm deep, at the paper's stiffnesses from 0.68
    Nm/rad up, trial 0): the campaign's raw sweep (its compiled batch, not timed), the
    P3 tables and the state P2 ends in (jaxpalp, not timed), and what the sweep is."""
    import importlib

    from jaxpalp import sim
    from jaxpalp.grid import DIRECTIONS, PAPER_STIFFNESSES
    from jaxpalp.sim import sweep as sw

    camp = importlib.import_module("jaxpalp.sim.campaign")  # the module, not the function
    from jaxpalp.sim.dynamics import sweep_tables

    # the campaign's cells, as jaxpalp.sim.campaign lays them out for this key
    k_levels = np.asarray(PAPER_STIFFNESSES, np.float64)
    conds = sim.CONDITIONS
    k_surf, k_sweeps = jax.random.split(key)
    surface = sim.random_surface(k_surf)
    site_y = camp._site_y(jax.random.fold_in(k_surf, 1), conds, n_trials, camp.SITE_RANGE_MM)
    shift = camp.LATERAL_SHIFT_STEP_MM * (np.arange(n_trials) // camp.LATERAL_REPEATS)
    k0 = int(np.searchsorted(k_levels, 0.68 - 1e-9))
    out = []
    for j in range(n_reference):
        direction = DIRECTIONS[j % 2]
        protocol = sim.default_protocol(direction)
        c = camp._direction_cells(jax.random.fold_in(k_sweeps, DIRECTIONS.index(direction)),
                                  protocol, k_levels, conds, site_y, shift, surface, {}, {},
                                  batch_size)
        k = min(k0 + j // 2, len(k_levels) - 1)
        i = int(np.flatnonzero((c.ki == k) & (c.ci == conds.index("d4")) & (c.ti == 0))[0])
        raw = camp._simulate_batch(np.asarray([i]), c)
        raw = sw.RawSweep(*(a[0] for a in raw))
        flat = (c.ki[i] * c.n_c + c.ci[i]) * c.n_t + c.ti[i]
        k_zero, k_jit, k_tex, *_ = jax.random.split(jax.random.fold_in(c.key, int(flat)), 6)
        phantom = c.phantom._replace(
            nodule_depth_mm=np.float32([c.depth[i]]), nodule_x_mm=np.float32([c.x_c[i]]),
            nodule_y_mm=np.float32([c.y_c[i]]), nodule_present=np.float32([c.present[i]]))
        probe = c.probe.with_stiffness(float(k_levels[k]))
        start = np.asarray(c.start[i], np.float32)
        place = sw._place_probe(k_zero, k_jit, phantom, probe, protocol, start)
        ind_pre, pre = sw._approach_and_indent(place, phantom, probe, protocol)
        tables = sweep_tables(k_tex, phantom, probe, protocol, place.xj0, place.yj0,
                              place.z_zero, ind_pre[-1], pre.final[0])
        out.append((raw, tables, [float(v) for v in pre.final], phantom, probe, protocol,
                    c.start[i]))
    return out


def reference_campaign(key, n_reference: int = 2, n_trials: int = 25,
                       batch_size: int = 375) -> dict:
    """Time the reference on ``n_reference`` sweeps of the campaign of ``key`` (run after
    the campaign: its compiled batch simulates them); its agreement with jaxpalp's."""
    from hw_reference import scipy_features

    from jaxpalp.sim.sweep import to_recording

    sweeps = _reference_sweeps(key, n_reference, n_trials, batch_size)
    times, nfev, force_rms, prom_diff = [], [], [], []
    for raw, tables, (th0, r0, ne0), phantom, probe, protocol, start in sweeps:
        n3 = int(round(protocol.t_sweep_start_s * 1e4))
        t_eval = np.arange(protocol.n_sweep) / 1e4
        t0 = time.perf_counter()
        ode = _NumpySweep(tables, phantom, probe, protocol)
        f3, n = ode.solve(th0, r0, ne0, t_eval)
        force = raw.clean_force_n.astype(np.float64).copy()
        force[n3:n3 + f3.size] = f3
        ref = scipy_features(to_recording(raw._replace(force_n=force), probe, protocol, start))
        times.append(time.perf_counter() - t0)
        nfev.append(n)
        jax_force = raw.clean_force_n[n3:n3 + f3.size].astype(np.float64)
        force_rms.append(float(np.sqrt(np.mean((f3 - jax_force) ** 2))))
        same = scipy_features(to_recording(raw._replace(force_n=raw.clean_force_n.astype(
            np.float64)), probe, protocol, start))
        prom_diff.append(abs(ref.prominence - same.prominence))
    return {"reference_per_sweep_s": float(np.mean(times)), "reference_sweeps": len(times),
            "reference_rhs_evaluations": int(np.mean(nfev)),
            "reference_p3_force_rms_diff_n": float(np.max(force_rms)),
            "reference_prominence_abs_diff_n": float(np.max(prom_diff))}


# ---------------------------------------------------------------------------------------
# The benchmark
# ---------------------------------------------------------------------------------------


def run(n_trials: int = 25, out: str | None = None, seed: int = 0,
        n_reference: int = 2) -> dict:
    """Both sides; the result row (``common.row``) with every figure attached."""
    from common import row

    from jaxpalp.sim import campaign, save_campaign

    features_fn, features_name = _features()
    key = jax.random.PRNGKey(seed)
    # 15 x 5 x 5 = 375 cells a direction: one batch of the full campaign's shape
    t0 = time.perf_counter()
    campaign(key, n_trials=5, features_fn=features_fn, progress=False, batch_size=375)
    t_cold = time.perf_counter() - t0
    print(f"campaign, 750 sweeps, compile included: {t_cold:.1f} s", flush=True)
    t0 = time.perf_counter()
    res = campaign(key, n_trials=n_trials, features_fn=features_fn, progress=False,
                   batch_size=375)
    t_full = time.perf_counter() - t0
    n = int(res.dataset.prominence.size)
    print(f"campaign, {n} sweeps, warm: {t_full:.1f} s", flush=True)
    if out:
        save_campaign(res.dataset, out)
    ref = reference_campaign(key, n_reference, n_trials, 375)
    print(f"reference (solve_ivp + scipy / pybaselines): {ref['reference_per_sweep_s']:.2f} s "
          f"a sweep over {ref['reference_sweeps']}", flush=True)
    return row(
        "campaign, per sweep with features", t_full / n, ref["reference_per_sweep_s"],
        "scipy solve_ivp (LSODA) P3 + scipy savgol + pybaselines asls, "
        f"{ref['reference_sweeps']} sweeps",
        target=f"{n} sweeps <= 60 s", n_sweeps=n, campaign_warm_with_features_s=t_full,
        campaign_750_cold_s=t_cold, features=features_name,
        paper_fe_reference_s=PAPER_FE_S, paper_fe_over_campaign=PAPER_FE_S / t_full,
        load_average_1min=os.getloadavg()[0], **ref,
        constants={"campaign_warm_with_features_s": "<= 60 s",
                   "paper_fe_reference_s": "the paper's 2D FE: 27 h on 16 cores"})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--reference", type=int, default=2, help="sweeps of the reference")
    ap.add_argument("--out", default=None, help="save the campaign Dataset (netCDF)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    r = run(args.trials, args.out, args.seed, args.reference)
    for k, v in r.items():
        print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")


if __name__ == "__main__":
    main()
