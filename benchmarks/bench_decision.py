"""Per-sweep decision latency: belief update + stiffness selection, each rule.

jaxpalp: the controller's jitted ``step`` (observe, next action and the stopping rule in
one dispatch) as the rig runner calls it, the old state's buffers donated
(``donate=True``), on the shipped model (``models.default_tables``: truncated normal, 3
components): the controller's own compiled program (its tables closed over, the call
passing the state and the features). Beside it, in the same process: the shared program
that takes the controller as an argument (``jaxpalp.controller.compiled.donating_step``:
every leaf of the controller passed per call), and an
identity jit of the step's own arguments (the floor of one dispatch). Reference: a plain
float64 numpy implementation of the same step (mixture log-density at F, Eq. 3 update,
Eq. 4 KL, and the rule: Var(F_K) under Eq. 2, or I(F; d) on the same precomputed
quadrature). Same tables, same prominences; the two jaxpalp paths' results are checked
equal. Targets: <= 0.1 ms (min-variance) and <= 0.2 ms (information gain), no slower
than numpy.

The information-gain row also times, in the same turns, the step of the controller
``jaxpalp palpate`` runs with no option (:func:`palpate_controller`: the shipped model of
the zero over the nodule with its site effect, peak-width term and x offset, the eig rule
and palpate's detection options), a longitudinal sweep's prominence, x, y and peak width
in (``palpate_defaults_s``; no numpy reference: the joint depth x site-effect belief with
the width's Gaussian sequence is the jitted step's own).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from common import interleaved_medians, row
from scipy.special import log_ndtr, xlogy

import models
from jaxpalp import Controller, Grid
from jaxpalp.controller import DETECTION_DEFAULTS
from jaxpalp.controller import compiled as controller_compiled
from jaxpalp.policy import eig_quadrature

TARGETS = {"min_variance": "<= 0.1 ms, >= 1x", "eig": "<= 0.2 ms, >= 1x"}


class NumpyController:
    """The same per-sweep step in plain numpy (float64), as a lab would first write it."""

    def __init__(self, lat, lon, rule, k_detect_index):
        self.t = {}
        for d, t in (("lat", lat), ("lon", lon)):
            w, m, s = (np.asarray(a, np.float64) for a in (t.weights, t.means, t.scales))
            w = w / w.sum(-1, keepdims=True)
            log_mass = log_ndtr(m / s) if t.family == "truncnormal" else np.zeros_like(m)
            with np.errstate(divide="ignore"):
                self.t[d] = (t.family, w, m, s, np.log(w) - np.log(s) - log_mass)
        self.rule = rule
        self.k_detect = k_detect_index
        n = self.t["lon"][1].shape[1] - 1
        self.p_n, self.p_d = 0.5, np.full(n, 1 / n)
        _, w, m, s, _ = self.t["lon"]
        fam = lon.component_family
        cm, cv = (np.asarray(a, np.float64) for a in fam.moments(lon.means, lon.scales))
        self.cell_mean = (w * cm).sum(-1)[:, :-1]
        self.cell_var = (w * (cv + cm**2)).sum(-1)[:, :-1] - self.cell_mean**2
        if rule == "eig":
            q = eig_quadrature(lon)
            self.ratio, self.mass, self.self_info = (np.asarray(a, np.float64) for a in q[:3])

    def _log_lik(self, d, f, k):
        family, _, m, s, c = self.t[d]
        m, s, c = m[k], s[k], c[k]
        if family == "lognormal":
            y, jac, ok = np.log(max(f, 1e-300)), -np.log(max(f, 1e-300)), f > 0
        else:
            y, jac, ok = f, 0.0, family == "normal" or f >= 0
        if not ok:
            return np.full(m.shape[0], -np.inf)
        z = (y - m) / s
        comp = c - 0.5 * z * z - 0.5 * np.log(2 * np.pi)
        mx = comp.max(-1, keepdims=True)
        return (mx + np.log(np.exp(comp - mx).sum(-1, keepdims=True)))[:, 0] + jac

    def observe(self, direction, k, f):
        ll = self._log_lik("lat" if direction == 0 else "lon", f, k)
        lik = np.exp(ll - ll.max())
        p_fn = self.p_d @ lik[:-1]
        post_n = self.p_n * p_fn / (self.p_n * p_fn + (1 - self.p_n) * lik[-1])
        post_d = self.p_d * lik[:-1] / p_fn
        with np.errstate(divide="ignore", invalid="ignore"):
            kl_n = xlogy(post_n, post_n / self.p_n) + xlogy(1 - post_n,
                                                            (1 - post_n) / (1 - self.p_n))
            kl_d = np.sum(np.where(post_d > 0, post_d * np.log(post_d / self.p_d), 0.0))
        self.p_n, self.p_d = min(max(post_n, 1e-12), 1 - 1e-12), post_d
        return kl_n if direction == 0 else kl_d

    def next_action(self):
        if self.p_n < 0.8:
            return 0, self.k_detect
        if self.rule == "min_variance":
            mean = self.cell_mean @ self.p_d
            var = (self.cell_var + (self.cell_mean - mean[:, None]) ** 2) @ self.p_d
            return 1, int(np.argmin(var))
        s = self.ratio @ self.p_d
        with np.errstate(divide="ignore", invalid="ignore"):
            slogs = np.where(s > 0, s * np.log(s), 0.0)
        mi = self.self_info @ self.p_d - (self.mass * slogs).sum(-1)
        return 1, int(np.argmax(mi))


def palpate_controller() -> Controller:
    """The controller ``jaxpalp palpate --rig ...`` runs with no other option."""
    from jaxpalp.cli.tables import shipped_controller

    return shipped_controller(**DETECTION_DEFAULTS)


def _palpate_step(prominences):
    """The donated step of :func:`palpate_controller` on longitudinal sweeps."""
    ctrl = palpate_controller()
    s0 = ctrl.init()
    s = ctrl.observe(s0, ctrl.next_action(s0), 1.0, x=1.0, y=2.0)
    a = ctrl.next_action(s)
    assert int(a.direction) == 1 and ctrl.width is not None and ctrl.site is not None
    carry = [jax.tree_util.tree_map(lambda x: x.copy(), s)]
    it = iter(prominences)

    def step(ctrl=ctrl, a=a, it=it, carry=carry):
        new, action, go = ctrl.step(carry[0], a, next(it, 0.2), x=1.0, y=2.0, width=6.0,
                                    donate=True)
        carry[0] = jax.block_until_ready(new)
        return action

    return step


def run(repeats: int = 300) -> list[dict]:
    grid = Grid.paper()
    tables = models.default_tables(grid)
    lat, lon = tables["lateral"], tables["longitudinal"]
    rng = np.random.default_rng(0)
    prominences = rng.uniform(0.15, 0.45, repeats + 50).astype(np.float32)
    rows = []
    for rule in ("min_variance", "eig"):
        ctrl = Controller(grid, lat, lon, rule=rule)
        s0 = ctrl.init()
        s_long = ctrl.observe(s0, ctrl.next_action(s0), 1.0, x=1.0, y=2.0)  # longitudinal now
        a_long = ctrl.next_action(s_long)
        it = iter(prominences)

        def step_kept(ctrl=ctrl, s=s_long, a=a_long, it=it):
            # one sweep's features in, the next action out, the old state kept
            return jax.block_until_ready(ctrl.step(s, a, next(it, 0.2)))

        carry = [jax.tree_util.tree_map(lambda x: x.copy(), s_long)]
        it_d = iter(prominences)

        def step_donated(ctrl=ctrl, a=a_long, it=it_d, carry=carry):
            # the rig runner's call: the old state's buffers go to the new state (the
            # step computes both rules' branches whatever the belief: the same work)
            new, action, go = ctrl.step(carry[0], a, next(it, 0.2), donate=True)
            carry[0] = jax.block_until_ready(new)
            return action

        ref = NumpyController(lat, lon, rule, grid.k_detect_index)
        ref.observe(0, grid.k_detect_index, 1.0)
        it2 = iter(prominences)
        d0, k0 = ref.next_action()

        def step_np(ref=ref, it2=it2, d0=d0, k0=k0):
            ref.p_n, ref.p_d = 0.99, np.full(grid.n_depth, 1 / grid.n_depth)
            ref.observe(d0, k0, float(next(it2, 0.2)))
            return ref.next_action()

        carry_shared = [jax.tree_util.tree_map(lambda x: x.copy(), s_long)]
        it_s = iter(prominences)

        def step_shared(ctrl=ctrl, a=a_long, it=it_s, carry=carry_shared):
            # the shared program: the controller's every leaf passed with the state
            new, action, go = controller_compiled.donating_step(ctrl, carry[0], a, next(it, 0.2),
                                                            jnp.nan, jnp.nan)
            carry[0] = jax.block_until_ready(new)
            return action

        identity = jax.jit(lambda *args: args)

        def dispatch_floor(s=s_long, a=a_long, identity=identity):
            # the step's own arguments in and out (its outputs are a state and an action)
            return jax.block_until_ready(identity(s, a, 0.2, jnp.nan, jnp.nan))

        # timed in turns: the load of a busy machine weighs on every path alike
        fns = {"kept": step_kept, "donated": step_donated, "shared": step_shared,
               "floor": dispatch_floor, "numpy": step_np}
        if rule == "eig":
            fns["palpate"] = _palpate_step(prominences)
        t = interleaved_medians(fns, repeats=repeats)
        extra = {} if rule != "eig" else {"palpate_defaults_s": t["palpate"]}
        t_kept, t_don, t_shared, t_floor, t_np = (t[k] for k in ("kept", "donated", "shared",
                                                                 "floor", "numpy"))
        # the two programs compute the same step: one more of each, from the same state
        f = np.float32(0.3)
        own = ctrl.step(s_long, a_long, f)
        shared = controller_compiled.step_jit(ctrl, s_long, a_long, f, jnp.nan, jnp.nan)
        same = all(bool(jnp.array_equal(x, y, equal_nan=True)) for x, y in zip(
            jax.tree_util.tree_leaves((own[0].record, own[0].scalars, own[0].belief, own[1:])),
            jax.tree_util.tree_leaves((shared[0].record, shared[0].scalars, shared[0].belief,
                                       shared[1:])), strict=True))
        rows.append(row(f"decision latency ({rule})", t_don, t_np, "numpy float64 step",
                        target=TARGETS[rule], kept_state_s=t_kept, shared_program_s=t_shared,
                        shared_over_own=t_shared / t_don, dispatch_floor_s=t_floor,
                        same_as_shared=same,
                        state_leaves=len(jax.tree_util.tree_leaves(s_long)),
                        controller_leaves=len(jax.tree_util.tree_leaves(ctrl)), **extra))
    return rows


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:<32} jaxpalp {r['jaxpalp'] * 1e3:8.3f} ms (donated; "
              f"{r['kept_state_s'] * 1e3:.3f} ms keeping the state; shared program "
              f"{r['shared_program_s'] * 1e3:.3f} ms, {r['shared_over_own']:.2f}x; dispatch "
              f"floor {r['dispatch_floor_s'] * 1e3:.3f} ms; same {r['same_as_shared']})   numpy "
              f"{r['reference'] * 1e3:8.3f} ms   ratio {r['ratio']:6.2f}x   ({r['target']}; "
              f"{r['state_leaves']} state leaves, {r['controller_leaves']} controller leaves)"
              + (f"; palpate's defaults {r['palpate_defaults_s'] * 1e3:.3f} ms"
                 if "palpate_defaults_s" in r else ""))
