"""The paper's evaluation, reproduced in simulation: policies x likelihoods, a report.

Protocol (after the paper's "Evaluation of the algorithm"): nodules at 2, 4, 6 and 8 mm
and no nodule. The likelihoods are fitted on a *training* campaign; the episodes sense a
*held-out* campaign simulated with another key (another uneven surface, other sweep
noise: "nodules not used for fitting"). Two fidelities:

- **prominence level**: every sweep resamples a trial of the held-out campaign at the
  action's (direction, stiffness, condition) (:func:`jaxpalp.evaluation.campaign_sense`):
  the empirical distribution of simulated sweeps, no model in between; thousands of
  episodes per configuration, batched and sharded.
- **trace level**: see :mod:`fitting.trace_eval` (raw simulated sweeps through the signal
  pipeline inside the episode loop), when available.

Policies: min-variance (the paper's), expected information gain, fixed 0.68, random.
Likelihoods: the fitted mixtures (``models.to_table`` of a fitted model, or its
posterior-predictive table) and the paper's KDE route (``models.fit_kde`` on the
training campaign).
"""

from __future__ import annotations

import datetime
import json
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpalp import Controller, Grid, Thresholds
from jaxpalp.controller import RULES
from jaxpalp.evaluation import (
    campaign_episode,
    campaign_sense,
    protocol_cells,
    run_batched,
    summarise,
)
from jaxpalp.report import plot_palpations, result_dict, sweep_rows

CASE_DEPTHS_MM = (2.0, 4.0, 6.0, 8.0)


@dataclass
class EvalConfig:
    """What ``evaluate`` runs (defaults: the full protocol)."""

    episodes_per_case: int = 2000
    rules: tuple[str, ...] = RULES
    likelihoods: tuple[str, ...] = ("mixture", "kde")
    thresholds: Thresholds = Thresholds()
    seed: int = 0
    threshold_sweep: bool = True
    trace_episodes_per_case: int = 20
    trace_rules: tuple[str, ...] = ("min_variance", "eig")
    progress: bool = False


def condition_lookup(grid: Grid, depths_mm) -> np.ndarray:
    """cell -> campaign condition index (depth cells of the cases, then no nodule)."""
    look = np.full(grid.n_depth + 1, -1, np.int32)
    for c, d in enumerate(depths_mm):
        look[grid.depth_index(d)] = c
    look[grid.n_depth] = len(depths_mm)
    return look


def held_out_prominences(test_ds, grid: Grid) -> np.ndarray:
    """(direction, stiffness, condition, trial) prominences of the held-out campaign,
    invalid trials as NaN, on the grid's stiffness levels and the cases' conditions."""
    p = test_ds["prominence"].transpose("direction", "stiffness", "condition", "trial")
    if "valid" in test_ds:
        p = p.where(test_ds["valid"].transpose(*p.dims))
    p = p.sel(direction=["lateral", "longitudinal"])
    k = test_ds["stiffness"].values
    if len(k) != grid.n_stiffness or not np.allclose(k, grid.stiffnesses, atol=1e-6):
        raise ValueError(
            f"test campaign: stiffness: expected the grid's levels {grid.stiffnesses.tolist()}, "
            f"got {k.tolist()}"
        )
    want = [f"d{int(d)}" for d in CASE_DEPTHS_MM] + ["none"]
    return np.asarray(p.sel(condition=want).values, np.float32)


def run_configuration(
    grid: Grid, tables: dict, rule: str, prominence: np.ndarray, cfg: EvalConfig, key
):
    """Episodes of one (likelihood tables, rule) configuration against the held-out data."""
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"],
                      thresholds=cfg.thresholds, rule=rule)
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    arr = jnp.asarray(prominence)
    cells = protocol_cells(grid, CASE_DEPTHS_MM, cfg.episodes_per_case)
    chunk = 4096
    if ctrl.eig is not None:  # the batched I(F; d) products hold (S, n_F, chunk) floats
        per_episode = 12 * ctrl.eig.pdf_log_pdf.shape[0] * ctrl.eig.pdf_log_pdf.shape[1]
        chunk = int(max(64, min(chunk, 2e9 // per_episode)))
    out, _ = run_batched(ctrl, None, cells, key, progress=cfg.progress, desc=f"{rule}",
                         chunk=chunk, episode=(campaign_episode, (arr, look)))
    return ctrl, out


def representative_palpations(ctrl: Controller, prominence, key) -> list:
    """One palpation per nodule depth, as (depth, rows, result) for the Fig. 14 plot."""
    from jaxpalp.controller import run_episode

    grid = ctrl.grid
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    arr = jnp.asarray(prominence)
    cells = protocol_cells(grid, CASE_DEPTHS_MM, 1)[:-1]

    def one(k, cell):
        return run_episode(ctrl, campaign_sense(arr, look[cell]), k)

    states = jax.jit(jax.vmap(one))(jax.random.split(key, len(cells)), jnp.asarray(cells))
    out = []
    for i, d in enumerate(CASE_DEPTHS_MM):
        st = jax.tree.map(lambda a, i=i: a[i], states)
        out.append((d, sweep_rows(ctrl, st), result_dict(ctrl, st)))
    return out


def tradeoff(grid, tables, prominence, cfg: EvalConfig, key, rule="eig") -> list[dict]:
    """Depth RMSE and sweeps over a grid of (P_d^th, IG^th) (P_N^th fixed)."""
    rows = []
    small = EvalConfig(**{**cfg.__dict__, "episodes_per_case": max(cfg.episodes_per_case // 4,
                                                                   50), "progress": False})
    for p_d in (0.5, 0.6, 0.7, 0.8, 0.9):
        for ig in (0.005, 0.02, 0.05):
            small.thresholds = Thresholds(cfg.thresholds.p_nodule, p_d, ig)
            ctrl, out = run_configuration(grid, tables, rule, prominence, small, key)
            s = summarise(out, grid.depths, ctrl.thresholds.p_nodule)["overall"]
            rows.append({"p_depth": p_d, "info_gain": ig, **s})
    return rows


def trace_evaluation(grid, tables, test_seed: int, cfg: EvalConfig, key) -> dict:
    """Trace-level episodes (raw simulated sweeps through the signal pipeline).

    The phantom's surface is the held-out campaign's (``random_surface`` of the test
    seed); every episode places its nodule and lateral line at random
    (``jaxpalp.evaluation.trace_geometry``).
    """
    from jaxpalp import sim
    from jaxpalp.evaluation import trace_level

    surface = sim.random_surface(jax.random.key(test_seed))
    phantom = sim.ecoflex_phantom(surface=surface, nodule_depth_mm=[5.0], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
    probe = sim.vlm_probe(grid.k_detect)
    cells = protocol_cells(grid, CASE_DEPTHS_MM, cfg.trace_episodes_per_case)
    out = {"episodes_per_case": cfg.trace_episodes_per_case, "summaries": {}}
    rows = ["| policy | detection | false pos. | depth RMSE mm | worst mm | (x, y) RMSE mm | "
            "localised | sweeps med (min-max) |", "|" + " --- |" * 8]
    for rule in cfg.trace_rules:
        ctrl = Controller(grid, tables["lateral"], tables["longitudinal"],
                          thresholds=cfg.thresholds, rule=rule, max_sweeps=15)
        o, xy, _ = trace_level(ctrl, phantom, probe, cells, key, chunk=len(cells),
                            progress=cfg.progress, desc=f"trace {rule}")
        summ = summarise(o, grid.depths, ctrl.thresholds.p_nodule,
                         true_xy_mm=(xy[:, 0], xy[:, 1]))
        out["summaries"][rule] = summ
        v = summ["overall"]
        rows.append(
            f"| {rule} | {_fmt(v.get('detection_rate'))} | {_fmt(v.get('false_positive_rate'))} | "
            f"{_fmt(v.get('depth_rmse_mm'))} | {_fmt(v.get('depth_max_abs_error_mm'))} | "
            f"{_fmt(v.get('xy_rmse_mm'))} | {_fmt(v.get('localised_rate'))} | "
            f"{_fmt(v.get('sweeps_median'), 1)} ({v.get('sweeps_min')}-{v.get('sweeps_max')}) |"
        )
    out["markdown"] = (f"{cfg.trace_episodes_per_case} episodes per case, mixture likelihoods.\n\n"
                       + "\n".join(rows))
    return out


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown_report(results: dict) -> str:
    """The report's markdown from the results dict of :func:`evaluate`."""
    meta = results["meta"]
    lines = [
        "# jaxpalp evaluation: Algorithm 1 in simulation",
        "",
        f"Date {meta['date']}; machine: {meta['machine']}.",
        f"Episodes per case: {meta['episodes_per_case']} (prominence level: resampled "
        f"held-out simulated campaign, seed {meta['test_seed']}; likelihoods fitted on the "
        f"training campaign, seed {meta['train_seed']}). Thresholds P_N^th, P_d^th, IG^th = "
        f"{tuple(meta['thresholds'])}. Model: {meta['model']}.",
        "",
        "Depth RMSE and worst error are over the detected episodes. The paper (experimental "
        "likelihoods): 100 % detection, depth RMSE 0.27 mm (max 0.53), median 5 sweeps (3-10).",
        "",
        "## Overall, per likelihood and policy",
        "",
        "| likelihood | policy | detection | false pos. | min P(N) 1st (nodule) | "
        "max P(N) 1st (none) | depth RMSE mm | worst mm | sweeps med (min-max) | "
        "final max P(d) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key, s in results["prominence"].items():
        like, rule = key.split("/")
        o = s["overall"]
        lines.append(
            f"| {like} | {rule} | {_fmt(o.get('detection_rate'))} | "
            f"{_fmt(o.get('false_positive_rate'), 4)} | {_fmt(o.get('p_nodule_first_min'), 4)} | "
            f"{_fmt(o.get('p_nodule_first_max'), 4)} | {_fmt(o.get('depth_rmse_mm'))} | "
            f"{_fmt(o.get('depth_max_abs_error_mm'))} | {_fmt(o.get('sweeps_median'), 1)} "
            f"({o.get('sweeps_min')}-{o.get('sweeps_max')}) | "
            f"{_fmt(o.get('final_max_p_depth_median'))} |"
        )
    for key, s in results["prominence"].items():
        if not key.startswith("mixture/"):
            continue
        lines += ["", f"## Per case: {key}", "",
                  "| case | episodes | detection / false pos. | depth RMSE mm | worst mm | "
                  "sweeps med (min-max) | final max P(d) |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for c in s["cases"]:
            rate = c.get("detection_rate", c.get("false_positive_rate"))
            lines.append(
                f"| {c['case']} | {c['episodes']} | {_fmt(rate, 4)} | "
                f"{_fmt(c.get('depth_rmse_mm'))} | {_fmt(c.get('depth_max_abs_error_mm'))} | "
                f"{_fmt(c.get('sweeps_median'), 1)} ({c.get('sweeps_min')}-"
                f"{c.get('sweeps_max')}) | {_fmt(c.get('final_max_p_depth_median'))} |"
            )
    if results.get("skipped"):
        lines += ["", f"Not run: {', '.join(results['skipped'])} (the KDE route has one "
                  "component per calibration sample, which makes the I(F; d) quadrature grid "
                  "about 25 times the mixture's)."]
    if results.get("trace"):
        lines += ["", "## Trace level (raw simulated sweeps through the signal pipeline)", ""]
        lines.append(results["trace"].get("markdown", ""))
    if results.get("tradeoff"):
        lines += ["", "## Threshold trade-off (mixture / eig)", "",
                  "| P_d^th | IG^th | depth RMSE mm | sweeps median | detection |",
                  "| --- | --- | --- | --- | --- |"]
        for r in results["tradeoff"]:
            lines.append(f"| {r['p_depth']} | {r['info_gain']} | {_fmt(r['depth_rmse_mm'])} | "
                         f"{_fmt(r['sweeps_median'], 1)} | {_fmt(r['detection_rate'])} |")
        lines += ["", "![trade-off](tradeoff.png)"]
    lines += ["", "## Representative palpations (Fig. 14 style)", ""]
    for name in results.get("figures", []):
        lines.append(f"![{name}]({name})")
    return "\n".join(lines) + "\n"


def plot_tradeoff(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for ig in sorted({r["info_gain"] for r in rows}):
        rs = [r for r in rows if r["info_gain"] == ig]
        ax.plot([r["sweeps_median"] for r in rs], [r["depth_rmse_mm"] for r in rs], "o-",
                label=f"IG^th = {ig}")
        for r in rs:
            ax.annotate(f"{r['p_depth']}", (r["sweeps_median"], r["depth_rmse_mm"]), fontsize=7)
    ax.set_xlabel("median sweeps")
    ax.set_ylabel("depth RMSE (mm)")
    ax.set_title("trade-off over P_d^th (labels) and IG^th")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluate(model, kde, train_seed: int, test_ds, test_seed: int, out_dir, cfg: EvalConfig,
             machine: str = "", model_name: str = "") -> dict:
    """Run every configuration, write report.md, summary.json and figures into out_dir.

    Args:
        model: a fitted mixture model (``fitting.load`` / ``models.load_default``).
        kde: the KDE route fitted on the same training campaign (or None to skip it).
        train_seed: the training campaign's seed (reported).
        test_ds: the held-out campaign Dataset.
        test_seed: its seed (reported).
        out_dir: output folder (created).
        cfg: what to run.
    """
    import models

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = Grid.paper()
    prominence = held_out_prominences(test_ds, grid)
    likes = {}
    if "mixture" in cfg.likelihoods:
        likes["mixture"] = {d: models.to_table(model, grid, d) for d in models.DIRECTIONS}
    if "kde" in cfg.likelihoods and kde is not None:
        likes["kde"] = {d: models.to_table(kde, grid, d) for d in models.DIRECTIONS}
    key = jax.random.key(cfg.seed)
    results = {"meta": {
        "date": datetime.date.today().isoformat(), "machine": machine,
        "episodes_per_case": cfg.episodes_per_case, "train_seed": train_seed,
        "test_seed": test_seed, "thresholds": list(cfg.thresholds), "model": model_name,
        "devices": [str(d) for d in jax.local_devices()],
    }, "prominence": {}, "figures": []}
    for like, tables in likes.items():
        for rule in cfg.rules:
            if like == "kde" and rule == "eig" and tables["longitudinal"].n_components > 8:
                # one component per calibration sample makes the I(F; d) grid ~25x larger
                # than the mixture's: not run (documented in the report)
                results.setdefault("skipped", []).append(f"{like}/{rule}")
                continue
            ctrl, out = run_configuration(grid, tables, rule, prominence, cfg, key)
            results["prominence"][f"{like}/{rule}"] = summarise(out, grid.depths,
                                                                ctrl.thresholds.p_nodule)
            if like == "mixture" and rule in ("min_variance", "eig"):
                pal = representative_palpations(ctrl, prominence, jax.random.fold_in(key, 1))
                name = f"fig14_{rule}.png"
                plot_palpations(pal, grid.depths, str(out_dir / name),
                                f"{like} likelihoods, {rule} rule: P(d) after each sweep, IG, K")
                results["figures"].append(name)
    if cfg.trace_episodes_per_case > 0 and "mixture" in likes:
        results["trace"] = trace_evaluation(grid, likes["mixture"], test_seed, cfg,
                                            jax.random.fold_in(key, 2))
    if cfg.threshold_sweep and "mixture" in likes:
        results["tradeoff"] = tradeoff(grid, likes["mixture"], prominence, cfg, key)
        plot_tradeoff(results["tradeoff"], str(out_dir / "tradeoff.png"))
    (out_dir / "summary.json").write_text(json.dumps(results, indent=1, default=float))
    (out_dir / "report.md").write_text(markdown_report(results))
    return results
