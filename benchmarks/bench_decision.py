"""Per-sweep decision latency: belief update + stiffness selection, each rule.

jaxpalp: the controller's jitted ``observe`` then ``next_action`` (what the rig loop
calls per sweep) against a plain float64 numpy implementation of the same step
(mixture log-density at F, Eq. 3 update, Eq. 4 KL, and the rule: Var(F_K) under Eq. 2,
or I(F; d) on the same precomputed quadrature grid). Same tables, same prominences.
Target: >= 20x, and <= 1 ms median.
"""

from __future__ import annotations

import jax
import numpy as np
from common import median_time, row

from jaxpalp import Controller
from jaxpalp.io import load_synthetic_tables
from jaxpalp.policy import eig_nodes


class NumpyController:
    """The same per-sweep step in plain numpy (float64), as a lab would first write it."""

    def __init__(self, lat, lon, rule, k_detect_index):
        self.t = {
            d: tuple(np.asarray(a, np.float64) for a in (t.weights, t.means, t.scales))
            for d, t in (("lat", lat), ("lon", lon))
        }
        self.rule = rule
        self.k_detect = k_detect_index
        n = self.t["lon"][0].shape[1] - 1
        self.p_n, self.p_d = 0.5, np.full(n, 1 / n)
        if rule == "eig":
            nodes = eig_nodes(lon)
            self.nodes = [np.asarray(a, np.float64) for a in nodes]

    def _log_lik(self, d, f, k):
        w, m, s = (a[k] for a in self.t[d])
        z = (f - m) / s
        comp = np.log(w) - 0.5 * z * z - np.log(s) - 0.5 * np.log(2 * np.pi)
        mx = comp.max(-1, keepdims=True)
        return (mx + np.log(np.exp(comp - mx).sum(-1, keepdims=True)))[:, 0]

    def observe(self, direction, k, f):
        ll = self._log_lik("lat" if direction == 0 else "lon", f, k)
        lik = np.exp(ll - ll.max())
        p_fn = self.p_d @ lik[:-1]
        post_n = self.p_n * p_fn / (self.p_n * p_fn + (1 - self.p_n) * lik[-1])
        post_d = self.p_d * lik[:-1] / p_fn
        with np.errstate(divide="ignore", invalid="ignore"):
            kl_n = post_n * np.log(post_n / self.p_n) + (1 - post_n) * np.log(
                (1 - post_n) / (1 - self.p_n))
            kl_d = np.sum(np.where(post_d > 0, post_d * np.log(post_d / self.p_d), 0.0))
        self.p_n, self.p_d = min(max(post_n, 1e-12), 1 - 1e-12), post_d
        return kl_n if direction == 0 else kl_d

    def next_action(self):
        if self.p_n < 0.8:
            return 0, self.k_detect
        w, m, s = (a[:, :-1] for a in self.t["lon"])
        if self.rule == "min_variance":
            cm = (w * m).sum(-1)
            cv = (w * (s**2 + m**2)).sum(-1) - cm**2
            mean = cm @ self.p_d
            var = (cv + (cm - mean[:, None]) ** 2) @ self.p_d
            return 1, int(np.argmin(var))
        pdf_log_pdf, scaled, row_max, weights = self.nodes
        a = pdf_log_pdf @ self.p_d
        pred = np.log(np.maximum(scaled @ self.p_d, 1e-300)) + row_max
        mi = np.sum(weights * (a - np.exp(pred) * pred), -1)
        return 1, int(np.argmax(mi))


def run(repeats: int = 300) -> list[dict]:
    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    rng = np.random.default_rng(0)
    prominences = rng.uniform(0.1, 0.4, repeats + 50).astype(np.float32)
    rows = []
    for rule in ("min_variance", "eig"):
        # the controller a rig session runs (max_sweeps 30, the default): the step writes
        # its history out of place, so its cost grows with max_sweeps (10,000 rows of
        # P(d) are a 1.2 MB copy, ~0.2 ms, per step)
        ctrl = Controller(grid, lat, lon, rule=rule)
        s0 = ctrl.init()
        a_lat = ctrl.next_action(s0)
        s_long = ctrl.observe(s0, a_lat, 1.0, x=1.0, y=2.0)  # now in the longitudinal phase
        it = iter(prominences)

        a_long = ctrl.next_action(s_long)

        def step_jax(ctrl=ctrl, s=s_long, a=a_long, it=it):
            # one sweep's features in, the next action out (a single jitted dispatch)
            return jax.block_until_ready(ctrl.step(s, a, next(it, 0.2)))

        ref = NumpyController(lat, lon, rule, grid.k_detect_index)
        ref.observe(0, grid.k_detect_index, 1.0)
        it2 = iter(prominences)

        d0, k0 = ref.next_action()

        def step_np(ref=ref, it2=it2, d0=d0, k0=k0):
            ref.p_n, ref.p_d = 0.99, np.full(grid.n_depth, 1 / grid.n_depth)
            ref.observe(d0, k0, float(next(it2, 0.2)))
            return ref.next_action()

        t_jax = median_time(step_jax, repeats=repeats)
        t_np = median_time(step_np, repeats=repeats)
        rows.append(row(f"decision latency ({rule})", t_jax, t_np, "numpy float64 step",
                        target=">= 20x, <= 1 ms"))
    return rows


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:<32} jaxpalp {r['jaxpalp'] * 1e3:8.3f} ms   numpy "
              f"{r['reference'] * 1e3:8.3f} ms   ratio {r['ratio']:6.1f}x   ({r['target']})")
