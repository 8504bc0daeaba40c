"""Does another line or start decorrelate the error repeated sweeps of one site share, and
what is it made of? (figures in docs/evaluation.md)

Twelve uneven surfaces (keys 500-511), one 5 mm nodule at the origin, 0.65 Nm/rad,
longitudinal sweeps through the signal pipeline, 3 repeats per line. Lines: centred on the
nodule, offset 2 / 4 / 8 mm across it, and started 10 / +-20 mm further along it. For each
line the site deviation of mean log F (surface minus the mean over surfaces) is correlated
with the centred line's, and the centred one with the surface relief h(nodule) - h(start)
between the nodule and the point where the sweep finds its zero indentation.

Usage: ``.venv/bin/python benchmarks/site_decorrelation.py [--zero-along-mm 60]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

LINES = ((0.0, 0.0), (0.0, 2.0), (0.0, 4.0), (0.0, 8.0), (10.0, 0.0), (20.0, 0.0),
         (-20.0, 0.0))  # (start shift along x, offset across in y), mm


def measure(n_surfaces: int, repeats: int, zero_along_mm: float):
    import jax
    import jax.numpy as jnp

    from jaxpalp import sim
    from jaxpalp.signal import SignalParams, process_arrays

    lon = sim.longitudinal_protocol(zero_along_mm=zero_along_mm)
    probe = sim.vlm_probe(0.65)
    taxels = jnp.asarray(np.asarray(probe.taxel_positions_mm), jnp.float32)
    t_f, t_p, t_t = (jnp.asarray(a, jnp.float32) for a in (
        lon.force_time(), lon.position_time(), lon.tactile_time()))
    base = sim.ecoflex_phantom(nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    params = SignalParams()

    def prominence(key, surf_key, dx, dy):
        ph = base._replace(surface=sim.random_surface(surf_key))
        start = jnp.stack([dx - lon.sweep_sign * 0.5 * lon.length_mm, dy])
        raw = sim.simulate_raw(key, ph, probe, lon, start)
        return process_arrays(t_f, raw.force_n, t_p, raw.x_mm, raw.y_mm,
                              jnp.float32(lon.speed_mm_s), t_t, raw.tactile, taxels, 1.0,
                              direction="longitudinal", params=params, nan_free=True).prominence

    idx = [(s, i, r) for s in range(n_surfaces) for i in range(len(LINES)) for r in range(repeats)]
    keys = jnp.stack([jax.random.key(10000 + s * 100 + i * 10 + r) for s, i, r in idx])
    skeys = jnp.stack([jax.random.key(500 + s) for s, _, _ in idx])
    dx = jnp.asarray([LINES[i][0] for _, i, _ in idx], jnp.float32)
    dy = jnp.asarray([LINES[i][1] for _, i, _ in idx], jnp.float32)
    f = np.asarray(jax.jit(jax.vmap(prominence))(keys, skeys, dx, dy), float)
    f = f.reshape(n_surfaces, len(LINES), repeats)
    from jaxpalp.sim.phantom import surface_height_mm

    relief = []
    x_zero = -lon.sweep_sign * 0.5 * lon.length_mm + lon.sweep_sign * zero_along_mm
    for s in range(n_surfaces):
        surf = sim.random_surface(jax.random.key(500 + s))
        relief.append(float(surface_height_mm(surf, 0.0, 0.0))
                      - float(surface_height_mm(surf, x_zero, 0.0)))
    return f, np.asarray(relief)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--surfaces", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--zero-along-mm", type=float, default=0.0,
                    help="where the sweeps find their zero, mm along them (60: over the nodule)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    f, relief = measure(args.surfaces, args.repeats, args.zero_along_mm)
    dev = np.log(f).mean(-1)
    dev = dev - dev.mean(0)
    print(f"{args.surfaces} surfaces x {args.repeats} repeats, {time.perf_counter() - t0:.0f} s")
    print("line (start shift, offset) mm | mean F N | site sd of log F | corr with centred")
    for i, line in enumerate(LINES):
        r = np.corrcoef(dev[:, 0], dev[:, i])[0, 1]
        print(f"{line} | {f[:, i].mean():.4f} | {dev[:, i].std():.4f} | {r:.2f}")
    r = np.corrcoef(dev[:, 0], relief)[0, 1]
    a = np.stack([relief, np.ones_like(relief)], 1)
    resid = dev[:, 0] - a @ np.linalg.lstsq(a, dev[:, 0], rcond=None)[0]
    print(f"centred line vs h(nodule) - h(zero point): r = {r:.2f}; a linear fit leaves "
          f"sd {resid.std():.4f} of {dev[:, 0].std():.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
