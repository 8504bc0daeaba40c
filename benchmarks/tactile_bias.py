"""Lateral x error of the tactile estimate over the campaign's module shifts, per estimate.

Simulated lateral sweeps (``jaxpalp.sim``, the paper's protocol) over one nodule at
(0, 0), the module started at x = shift (0, 5, 10, 15, 20 mm, the campaign's shifts), at a
few sites (nodule depth and joint stiffness) with a few noise seeds each, through
``jaxpalp.signal.process`` with these ``SignalParams``:

* ``centroid``: ``tactile_method="centroid"``, the paper's thresholded centroid;
* ``fit``: the Gaussian bump fit on the plain map at the recording's taxel positions
  (``tactile_gain_normalise=False, tactile_deflection=False``);
* ``fit+gain``: the fit on the map divided by each taxel's baseline;
* ``fit+deflection``: the fit at the taxel positions of the deflected palm;
* ``fit+both``: both corrections;
* ``sweep``: the bump fitted to the frames around the peak, both corrections (the default
  ``SignalParams()``);
* ``sweep+bias curve``: ``sweep`` less the shipped model's calibrated tactile bias curve
  (``models.position``: fitted on the shipped model's own simulated campaign, another
  surface and other sweeps; ``SignalParams(tactile_x_correction=...)``), what
  ``palpate`` runs with that model.

The error is x_n minus the nodule's x (mm); y_n minus its y for the (x, y) RMSE. Prints,
per shift, the mean and the worst |error| of each estimate, and returns them. On this flat
phantom y is exact; :func:`y_study` measures the lateral y on a rough surface (the force
peak's y against the tactile fit's, ``SignalParams.lateral_y``).

``--limits`` measures what is left of the sweep fit's error by giving it, one at a time,
what a rig cannot know, from the simulator's own state (its joint angle and its noise-free
taxel pressures with and without the nodule, recomputed from the same phases as
``jaxpalp.sim.simulate_raw``; ``limits() -> dict``):

* ``no-nodule baseline``: the recorded frames over the simulator's no-nodule readings under
  the same joint angle (instead of each taxel's ALS baseline), the deflection estimated;
* ``clean pressure``: noise-free relative pressure rises (no taxel response curve, no noise)
  at the simulator's taxel positions;
* ``clean strain``: the relative rise of the strain, i.e. the layer's thinning H / h - 1
  alone (the bed's strain hardening taken out too): the fit's own limit.

Run: ``.venv/bin/python benchmarks/tactile_bias.py [--limits]`` (a minute or two on a CPU,
mostly simulation and compilation); ``run() -> dict`` returns the figures, and the run
writes them to benchmarks/results/tactile_bias.md (docs/tactile.md reads them).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxpalp.signal as sig
from jaxpalp.signal import tactile, tactile_fit
from jaxpalp.sim import ecoflex_phantom, lateral_protocol, simulate_sweep, vlm_probe

SHIFTS_MM = (0.0, 5.0, 10.0, 15.0, 20.0)
#: (nodule depth mm, joint stiffness Nm/rad) of each site.
SITES = ((3.0, 0.68), (5.0, 0.68), (5.0, 0.94), (8.0, 0.80))
SEEDS = 3
PLAIN = dict(tactile_gain_normalise=False, tactile_deflection=False)
ESTIMATES = {
    "centroid": sig.SignalParams(tactile_method="centroid"),
    "fit": sig.SignalParams(tactile_method="fit", **PLAIN),
    "fit+gain": sig.SignalParams(tactile_method="fit", tactile_deflection=False),
    "fit+deflection": sig.SignalParams(tactile_method="fit", tactile_gain_normalise=False),
    "fit+both": sig.SignalParams(tactile_method="fit"),
    "sweep": sig.SignalParams(),
}


def simulated_sweeps(seeds: int = SEEDS, sites=SITES, shifts=SHIFTS_MM):
    """The benchmark's lateral sweeps and the module shift (mm) of each."""
    protocol = lateral_protocol()
    recs, shift_of = [], []
    for site, (depth, k) in enumerate(sites):
        phantom = ecoflex_phantom(nodule_depth_mm=[depth], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
        probe = vlm_probe(k)
        for i, shift in enumerate(shifts):
            for seed in range(seeds):
                key = jax.random.PRNGKey(1000 * site + 10 * i + seed)
                recs.append(simulate_sweep(key, phantom, probe, protocol, (shift, -60.0)))
                shift_of.append(shift)
    return recs, np.asarray(shift_of)


def estimates() -> dict:
    """:data:`ESTIMATES` and ``sweep+bias curve`` (the shipped model's curve)."""
    from models import load_default
    from models.position import position_fit_of

    c = position_fit_of(load_default("start")).tactile_correction()
    return {**ESTIMATES, "sweep+bias curve": sig.SignalParams(tactile_x_correction=c)}


def run(seeds: int = SEEDS) -> dict:
    recs, shift_of = simulated_sweeps(seeds)
    chosen = estimates()
    out = {"shifts_mm": list(SHIFTS_MM), "sites": [list(s) for s in SITES], "seeds": seeds,
           "estimates": list(chosen)}
    for name, params in chosen.items():
        f = sig.process_batch(recs, params)
        err = np.asarray(f.x_n, np.float64)  # the nodule is at (0, 0)
        err_y = np.asarray(f.y_n, np.float64)
        out[name] = {
            "mean_abs_mm": [float(np.abs(err[shift_of == s]).mean()) for s in SHIFTS_MM],
            "mean_mm": [float(err[shift_of == s].mean()) for s in SHIFTS_MM],
            "worst_abs_mm": [float(np.abs(err[shift_of == s]).max()) for s in SHIFTS_MM],
            "worst_mm": float(np.abs(err).max()),
            "x_rmse_mm": float(np.sqrt(np.mean(err**2))),
            "y_rmse_mm": float(np.sqrt(np.mean(err_y**2))),
            "xy_rmse_mm": float(np.sqrt(np.mean(err**2 + err_y**2))),
            "fallbacks": int((~np.asarray(f.tactile_fit_ok)).sum()),
        }
    return out


#: The rough-surface y study: nodules, depth range (mm), the stiffness levels swept.
Y_NODULES, Y_DEPTHS_MM, Y_STIFFNESSES = 96, (2.0, 8.0), (0.68, 0.94)


def y_study(n: int = Y_NODULES) -> dict:
    """A lateral sweep's y on a rough surface: ``n`` nodules at random places and depths on
    one ``random_surface``, each crossed by a lateral sweep at a random shift (0-20 mm) and
    start, at each of :data:`Y_STIFFNESSES`; the y RMSE (mm) of the force peak's y
    (``lateral_y="peak"``, the paper's) and the tactile fit's (the default), overall and
    per depth third."""
    from jaxpalp.sim import random_surface

    rng = np.random.default_rng(3)
    surface = random_surface(jax.random.PRNGKey(21))
    protocol = lateral_protocol()
    recs, truth, depth = [], [], []
    for i in range(int(n)):
        x, y = rng.uniform(-30, 30, 2)
        d = rng.uniform(*Y_DEPTHS_MM)
        ph = ecoflex_phantom(surface=surface, nodule_depth_mm=[d], nodule_x_mm=[x],
                             nodule_y_mm=[y])
        start = (x + rng.uniform(0.0, 20.0), y - 60.0 + rng.uniform(-10.0, 10.0))
        for j, k in enumerate(Y_STIFFNESSES):
            recs.append(simulate_sweep(jax.random.PRNGKey(5000 + 10 * i + j), ph, vlm_probe(k),
                                       protocol, start))
            truth.append(y)
            depth.append(d)
    truth, depth = np.asarray(truth), np.asarray(depth)
    edges = np.linspace(*Y_DEPTHS_MM, 4)
    out = {"n": int(n), "stiffnesses": list(Y_STIFFNESSES), "bins": [
        f"[{a:g}, {b:g})" for a, b in zip(edges[:-1], edges[1:], strict=True)]}
    for name, lat_y in (("peak", "peak"), ("tactile", "tactile")):
        e = np.asarray(sig.process_batch(recs, sig.SignalParams(lateral_y=lat_y)).y_n) - truth
        out[name] = {"rmse_mm": float(np.sqrt(np.mean(e**2))), "bins_mm": [
            float(np.sqrt(np.mean(e[(depth >= a) & (depth < b)] ** 2)))
            for a, b in zip(edges[:-1], edges[1:], strict=True)]}
    return out


def _simulator_state(key, phantom, probe, protocol, start, indentation):
    """Joint angle (rad) at the tactile frames, the taxels' world (x, y) (mm), and their
    noise-free strains and pressures / p_sat with and without the nodule: the phases of
    ``jaxpalp.sim.simulate_raw`` (same key), ``indentation`` the recorded 10 kHz stream."""
    from jaxpalp.sim import sweep as S
    from jaxpalp.sim.contact import winkler_pressure_kpa
    from jaxpalp.sim.phantom import layer_thickness_mm, surface_height_mm
    from jaxpalp.sim.protocol import along_path, travel_mm

    k_zero, k_jit, k_tex, _, _, _ = jax.random.split(key, 6)
    place = S._place_probe(k_zero, k_jit, phantom, probe, protocol, start)
    ind_pre, pre = S._approach_and_indent(place, phantom, probe, protocol)
    th_a, r_a, ne_a = pre.final
    tables = S.sweep_tables(k_tex, phantom, probe, protocol, place.xj0, place.yj0,
                            place.z_zero, ind_pre[-1], th_a)
    _, th_rows, state_b = S.dynamic_sweep(tables, th_a, r_a, ne_a, phantom, probe, protocol)
    hold = S._hold(place, tables, ind_pre[-1], state_b, phantom, probe, protocol)
    t_tac, t3 = jnp.asarray(protocol.tactile_time()), protocol.t_sweep_start_s
    th_all = jnp.concatenate([pre.theta, th_rows, hold.theta])
    t_all = np.concatenate([pre.t_s, t3 + tables.t_s[:-1], t3 + hold.t_s])
    theta = jnp.interp(t_tac, jnp.asarray(t_all), th_all)
    zj = place.z_zero - jnp.interp(t_tac, jnp.asarray(protocol.force_time()), indentation)
    xj, yj = along_path(place.xj0, place.yj0, travel_mm(protocol, t_tac), protocol.sweep_axis)
    alpha = jnp.deg2rad(probe.angle_deg) - theta[:, None]
    arm = probe.link_length_mm - probe.taxel_s_mm[None, :]
    x = xj[:, None] + arm * jnp.cos(alpha)
    y = yj[:, None] + probe.taxel_w_mm[None, :]
    delta = jnp.maximum(surface_height_mm(phantom.surface, x, y)
                        - (zj[:, None] - arm * jnp.sin(alpha)), 0.0)
    bare = phantom._replace(nodule_present=jnp.zeros_like(phantom.nodule_present))
    e1 = delta / layer_thickness_mm(phantom, x, y)
    e0 = delta / layer_thickness_mm(bare, x, y)
    psat = probe.taxel_saturation_kpa
    return dict(theta=theta, x=x, y=y, strain=e1, strain0=e0,
                p=winkler_pressure_kpa(phantom, e1) / psat,
                p0=winkler_pressure_kpa(bare, e0) / psat)


def limits(seeds: int = SEEDS) -> dict:
    """The sweep fit's x error given, one at a time, what a rig cannot know (module doc)."""
    protocol = lateral_protocol()
    recs, shift_of = simulated_sweeps(seeds)
    feats = sig.process_batch(recs)
    state = jax.jit(_simulator_state, static_argnums=(3,))
    p = sig.SignalParams()
    fit = jax.jit(jax.vmap(lambda v, m, pos, sh, c0: tactile_fit.fit_sweep_bump(
        v, m, pos, sh, c0, width_mm=p.tactile_fit_width_mm, shape_q=p.tactile_sweep_shape_q,
        prior=p.tactile_sweep_prior, n_steps=p.tactile_sweep_steps).position_mm[0]))
    cases = {"no-nodule baseline": [], "clean pressure": [], "clean strain": []}
    geo = []
    i = 0
    for site, (depth, k) in enumerate(SITES):
        phantom = ecoflex_phantom(nodule_depth_mm=[depth], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
        probe = vlm_probe(k)
        for j, shift in enumerate(SHIFTS_MM):
            for seed in range(seeds):
                rec = recs[i]
                key = jax.random.PRNGKey(1000 * site + 10 * j + seed)
                st = jax.tree.map(np.asarray, state(
                    key, phantom, probe, protocol, jnp.asarray([shift, -60.0], jnp.float32),
                    jnp.asarray(rec.indentation, jnp.float32)))
                t = rec.tactile_time - rec.force_time[0]
                t_pk = float(feats.t_peak[i]) - rec.force_time[0]
                near = (np.abs(t - t_pk) <= p.tactile_sweep_half_s)[:, None]
                px, py = float(feats.probe_x[i]), float(feats.probe_y[i])
                d_y = np.interp(t, rec.position_time - rec.force_time[0], rec.y) - py
                shift_est = np.stack([np.zeros_like(d_y), d_y], 1)
                theta = tactile.joint_deflection(jnp.float32(feats.peak_force[i]),
                                                 jnp.float32(k))
                pos_est = np.asarray(tactile.deflected_positions(
                    jnp.asarray(rec.taxel_positions, jnp.float32), theta))
                k_pk = int(np.argmin(np.abs(t - t_pk)))
                pos_true = np.stack([st["x"][k_pk] - px, st["y"][k_pk] - py], 1)
                shift_true = np.stack([st["x"][:, 0] - st["x"][k_pk, 0],
                                       st["y"][:, 0] - st["y"][k_pk, 0]], 1)
                b0 = np.tanh(st["p0"])
                ok = b0 >= p.tactile_min_baseline
                cases["no-nodule baseline"].append(
                    (np.where(ok, (rec.tactile - b0) / np.where(ok, b0, 1.0), 0.0),
                     near & ok, pos_est, shift_est, px))
                ok = st["p0"] > 1e-3
                cases["clean pressure"].append(
                    (np.where(ok, st["p"] / np.where(ok, st["p0"], 1.0) - 1.0, 0.0), near & ok,
                     pos_true, shift_true, px))
                ok = st["strain0"] > 1e-4
                cases["clean strain"].append(
                    (np.where(ok, st["strain"] / np.where(ok, st["strain0"], 1.0) - 1.0, 0.0),
                     near & ok, pos_true, shift_true, px))
                geo.append(np.rad2deg(float(theta) - st["theta"][k_pk]))
                i += 1
    start = np.stack([np.asarray(feats.x_n) - np.asarray(feats.probe_x),
                      np.zeros(len(recs))], 1)
    out = {"shifts_mm": list(SHIFTS_MM), "theta_error_deg": [float(np.mean(geo)),
                                                             float(np.abs(geo).max())]}
    for name, rows in cases.items():
        v, m, pos, sh, px = (np.array(a) for a in zip(*rows, strict=True))
        x = np.asarray(fit(jnp.asarray(v, jnp.float32), jnp.asarray(m), jnp.asarray(
            pos, jnp.float32), jnp.asarray(sh, jnp.float32), jnp.asarray(start, jnp.float32)))
        err = px + x
        out[name] = {
            "mean_mm": [float(err[shift_of == s].mean()) for s in SHIFTS_MM],
            "worst_abs_mm": [float(np.abs(err[shift_of == s]).max()) for s in SHIFTS_MM],
            "worst_mm": float(np.abs(err).max()),
            "x_rmse_mm": float(np.sqrt(np.mean(err**2))),
        }
    return out


def print_limits(res: dict) -> None:
    lo, hi = res["theta_error_deg"]
    print(f"estimated minus simulated joint angle at the peak: mean {lo:+.2f}, worst "
          f"{hi:.2f} deg")
    print("sweep fit given  | per shift " + " ".join(f"{s:>11.0f}" for s in res["shifts_mm"])
          + " | worst  x RMSE")
    for name in ("no-nodule baseline", "clean pressure", "clean strain"):
        r = res[name]
        pairs = zip(r["mean_mm"], r["worst_abs_mm"], strict=True)
        cells = " ".join(f"{m:+5.2f}/{w:4.2f}" for m, w in pairs)
        print(f"{name:18s} | mean/worst {cells} | {r['worst_mm']:5.2f}  {r['x_rmse_mm']:5.2f}")


def write(res: dict, seconds: float) -> Path:
    """benchmarks/results/tactile_bias.md: the per-shift table, with date, machine and
    command."""
    import datetime

    from common import machine

    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    lines = ["# Lateral tactile x error over the campaign's shifts", "",
             f"{date}; {machine()}. Command: `python benchmarks/tactile_bias.py` "
             f"({seconds:.0f} s). Generated by benchmarks/tactile_bias.py (its docstring has "
             f"the design). {len(res['sites'])} sites (depth mm, stiffness Nm/rad) "
             f"{res['sites']} x {res['seeds']} seeds per shift; error = x_n - x (mm): mean "
             "/ worst |error| per module shift (mm).", "",
             "| estimate | " + " | ".join(f"{s:g}" for s in res["shifts_mm"])
             + " | worst | x RMSE | y RMSE | fallbacks |",
             "|---|" + "---|" * (len(res["shifts_mm"]) + 4)]
    for name in res["estimates"]:
        r = res[name]
        cells = " | ".join(f"{m:+.2f} / {w:.2f}" for m, w in zip(r["mean_mm"], r["worst_abs_mm"],
                                                                 strict=True))
        lines.append(f"| {name} | {cells} | {r['worst_mm']:.2f} | {r['x_rmse_mm']:.2f} | "
                     f"{r['y_rmse_mm']:.2f} | "
                     f"{r['fallbacks'] if name != 'centroid' else '-'} |")
    y = res.get("y")
    if y is not None:
        lines += ["", f"A lateral sweep's y on a rough surface (`y_study`): {y['n']} nodules at "
                  "random places and depths on one random surface, a lateral sweep across "
                  f"each at a random shift, at {y['stiffnesses']} Nm/rad; y RMSE (mm).", "",
                  "| y from | all | " + " | ".join(y["bins"]) + " |",
                  "|---|---|" + "---|" * len(y["bins"])]
        for name, label in (("peak", "force peak (the paper's)"),
                            ("tactile", "tactile fit (default)")):
            lines.append(f"| {label} | {y[name]['rmse_mm']:.2f} | "
                         + " | ".join(f"{v:.2f}" for v in y[name]["bins_mm"]) + " |")
    out = Path(__file__).parent / "results" / "tactile_bias.md"
    out.write_text("\n".join(lines) + "\n")
    return out


def main() -> None:
    import time

    if "--limits" in sys.argv[1:]:
        print_limits(limits())
        return
    t0 = time.perf_counter()
    res = run()
    res["y"] = y_study()
    print(f"y RMSE on a rough surface: force peak {res['y']['peak']['rmse_mm']:.2f} mm, "
          f"tactile fit {res['y']['tactile']['rmse_mm']:.2f} mm")
    print(f"{len(res['sites'])} sites x {res['seeds']} seeds per shift; error = x_n - x (mm)")
    print("estimate        | per shift " + " ".join(f"{s:>11.0f}" for s in res["shifts_mm"])
          + " | worst  x RMSE  y RMSE  (x,y) RMSE  fallbacks")
    for name in res["estimates"]:
        r = res[name]
        pairs = zip(r["mean_mm"], r["worst_abs_mm"], strict=True)
        cells = " ".join(f"{m:+5.2f}/{w:4.2f}" for m, w in pairs)
        print(f"{name:16s}| mean/worst {cells} | {r['worst_mm']:5.2f}  {r['x_rmse_mm']:5.2f}"
              f"   {r['y_rmse_mm']:5.2f}   {r['xy_rmse_mm']:5.2f}       "
              f"{r['fallbacks'] if name != 'centroid' else '-'}")
    print(f"wrote {write(res, time.perf_counter() - t0)}")


if __name__ == "__main__":
    main()
