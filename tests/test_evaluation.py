"""Batched evaluation: sharding, chunking, and the metrics against a hand computation."""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np

from jaxpalp import Controller
from jaxpalp.evaluation import Outcome, summarise
from jaxpalp.io import load_synthetic_tables


def test_summarise_against_hand_computation():
    depths = np.array([2.0, 4.0])
    out = Outcome(
        cell=np.array([0, 0, 1, 2, 2]),
        p_nodule=np.array([0.99, 0.5, 0.95, 0.1, 0.9]),
        p_nodule_first=np.array([0.9, 0.5, 0.8, 0.2, 0.85]),
        depth_mm=np.array([2.3, 9.0, 3.6, 5.0, 5.0]),
        max_p_depth=np.array([0.8, 0.1, 0.7, 0.05, 0.3]),
        x_mm=np.array([1.0, np.nan, 2.0, np.nan, 0.0]),
        y_mm=np.array([1.0, np.nan, 2.0, np.nan, 0.0]),
        sweeps=np.array([3, 1, 5, 1, 2]),
        n_rejected=np.zeros(5, int),
    )
    s = summarise(out, depths, 0.8, true_xy_mm=(np.zeros(5), np.zeros(5)))
    c2, c4, none = s["cases"]
    assert c2["detection_rate"] == 0.5
    assert abs(c2["depth_rmse_mm"] - 0.3) < 1e-12  # the missed episode has no depth estimate
    assert abs(c4["depth_rmse_mm"] - 0.4) < 1e-12
    assert none["false_positive_rate"] == 0.5 and none["p_nodule_first_max"] == 0.85
    o = s["overall"]
    assert abs(o["depth_rmse_mm"] - np.sqrt((0.09 + 0.16) / 2)) < 1e-12
    assert abs(o["depth_max_abs_error_mm"] - 0.4) < 1e-12
    assert o["detection_rate"] == 2 / 3 and o["sweeps_median"] == 3
    assert abs(c2["xy_rmse_mm"] - np.sqrt(2.0)) < 1e-12 and c2["localised_rate"] == 0.5


def test_results_do_not_depend_on_chunking_or_devices():
    """Two fake CPU devices and chunks of 16 against one device and chunks of 6 (padded
    last chunk): episode i's key is fold_in(key, i) whatever the split, so the outcomes
    agree (two compiled programs, one subprocess)."""
    code = textwrap.dedent(
        """
        import jax, numpy as np
        from jaxpalp import Controller
        from jaxpalp.evaluation import (episode_mesh, prominence_level, protocol_cells,
                                        summarise)
        from jaxpalp.io import load_synthetic_tables
        assert len(jax.devices()) == 2, jax.devices()
        grid, t, _ = load_synthetic_tables()
        ctrl = Controller(grid, t["lateral"], t["longitudinal"], max_sweeps=12)
        cells = protocol_cells(grid, n_per_case=6)
        key = jax.random.key(1)
        two = prominence_level(ctrl, t["lateral"], t["longitudinal"], cells, key, chunk=16)
        one = prominence_level(ctrl, t["lateral"], t["longitudinal"], cells, key, chunk=6,
                               mesh=episode_mesh(jax.devices()[:1]))
        for name, x, y in zip(one._fields, one, two):
            if x.dtype.kind in "iub":
                np.testing.assert_array_equal(x, y, err_msg=name)
            else:
                np.testing.assert_allclose(x, y, rtol=1e-6, err_msg=name)
        s = summarise(two, grid.depths, 0.8)
        assert len(s["cases"]) == 5 and s["cases"][-1]["case"] == "no nodule"
        assert len(set(np.asarray(two.sweeps).tolist())) > 1  # not one trivial episode
        print("OK", len(cells))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "OK 30" in r.stdout


def test_campaign_sense_draws_the_held_out_trials():
    from jaxpalp.controller import Action
    from jaxpalp.evaluation import campaign_sense

    rng = np.random.default_rng(0)
    arr = rng.uniform(0, 1, (2, 15, 5, 7)).astype(np.float32)
    sense = campaign_sense(arr, 3)
    draws = jax.vmap(lambda k: sense(k, Action(np.int32(1), np.int32(4)))[0])(
        jax.random.split(jax.random.key(0), 500))
    assert set(np.unique(np.asarray(draws))) == set(arr[1, 4, 3])


def test_sense_may_see_the_controller_state():
    import jax.numpy as jnp

    from jaxpalp import run_episode

    grid, t, _ = load_synthetic_tables()
    ctrl = Controller(grid, t["lateral"], t["longitudinal"], max_sweeps=6)

    def sense(key, action, state):  # a prominence that depends on the sweep count
        return jnp.where(state.sweeps == 0, 1.0, 0.2), jnp.nan, jnp.nan

    final = jax.jit(lambda k: run_episode(ctrl, sense, k, sense_sees_state=True))(
        jax.random.key(0))
    h = np.asarray(final.history.prominence[: int(final.sweeps)])
    assert h[0] == 1.0 and np.all(h[1:] == np.float32(0.2))


def test_trace_level_episodes_on_raw_simulated_sweeps():
    """The demo's path: sim -> signal pipeline -> fitted tables -> controller, batched."""
    import models
    from jaxpalp import Grid, sim
    from jaxpalp.evaluation import trace_level

    grid = Grid.paper()
    tables = models.default_tables(grid)
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], max_sweeps=4)
    phantom = sim.ecoflex_phantom(surface=sim.random_surface(jax.random.key(3)),
                                  nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    cells = np.asarray([0, grid.n_depth], np.int32)  # a nodule 2 mm deep, and none
    out, xy, states = trace_level(ctrl, phantom, sim.vlm_probe(grid.k_detect), cells,
                                  jax.random.key(0), chunk=2)
    # detected; not detected (an uneven surface can leave P(N) undecided, never above P_N^th)
    assert out.p_nodule[0] > 0.99 and out.p_nodule[1] < 0.8
    assert out.sweeps[1] <= 2 and 2 <= out.sweeps[0] <= 4
    assert abs(out.depth_mm[0] - 2.0) < 1.0
    assert np.hypot(out.x_mm[0] - xy[0, 0], out.y_mm[0] - xy[0, 1]) < 3.0
    # Without a nodule the first lateral sweep may still cross a raised patch of this
    # surface (0.12 N here, above every no-nodule prominence of the training campaign,
    # max 0.09 N): then the controller localises and its longitudinal sweep refutes it.
    if np.isfinite(out.x_mm[1]):
        from jaxpalp.controller import LATERAL, LONGITUDINAL

        dirs = np.asarray(states.history.direction)[1, : int(out.sweeps[1])]
        assert dirs[0] == LATERAL and LONGITUDINAL in dirs and out.p_nodule[1] < 1e-3
    assert int(states.n_rejected.sum()) == 0
