"""Reports of the command line: Fig. 14-style palpation plots, the evaluation report's
markdown and its trade-off plot.

Plotting needs matplotlib, the ``plot`` extra (``pip install 'jaxpalp[plot]'``); it is
imported only when a figure is drawn. The markdown is plain text from the results of
:func:`fitting.policy_study.run_study`.
"""

from __future__ import annotations

import math


def _pyplot():
    """matplotlib.pyplot on the file-only Agg backend, or a MissingExtraError."""
    from jaxpalp.extras import import_extra

    import_extra("matplotlib", "plot").use("Agg")
    return import_extra("matplotlib.pyplot", "plot")


def plot_palpations(
    palpations: list[tuple[float, list[dict], dict]],
    depths,
    path: str,
    title: str,
) -> None:
    """A Fig. 14-style figure: P(d) after each sweep (top); IG and stiffness (bottom).

    Args:
        palpations: (true depth mm, sweep rows, result) per column (rows and result as
            :func:`jaxpalp.summary.sweep_rows` / :func:`jaxpalp.summary.result_dict`).
        depths: the depth grid (mm).
        path: PNG path.
        title: the figure's title.
    """
    plt = _pyplot()
    n_col = len(palpations)
    fig, axes = plt.subplots(2, n_col, figsize=(3.2 * n_col, 5.6), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for col, (depth, rows, result) in enumerate(palpations):
        ax = axes[0, col]
        n = len(rows)
        for j, s in enumerate(rows):
            ax.plot(depths, s["p_depth"], color=cmap(j / max(n - 1, 1)), label=f"sweep {j + 1}")
        ax.axvline(depth, color="k", ls="--", lw=0.8)
        ax.set_title(f"nodule {depth:g} mm: est. {result['depth_mm']:.2f} mm", fontsize=9)
        ax.set_xlabel("depth d (mm)")
        if col == 0:
            ax.set_ylabel("P(d)")
        ax.legend(fontsize=6)
        ax2 = axes[1, col]
        sweeps = [s["sweep"] for s in rows]
        ax2.bar(sweeps, [s["info_gain_nats"] for s in rows], color="tab:blue", alpha=0.6)
        ax2.set_xlabel("sweep")
        if col == 0:
            ax2.set_ylabel("IG = KL (nats)")
        ax3 = ax2.twinx()
        ax3.plot(sweeps, [s["stiffness_nm_per_rad"] for s in rows], "o-", color="tab:red")
        ax3.set_ylim(0.64, 0.95)
        if col == n_col - 1:
            ax3.set_ylabel("stiffness K (Nm/rad)", color="tab:red")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_tradeoff(rows: list[dict], path: str) -> None:
    """Depth RMSE (mm) against median sweeps over (P_d^th, IG^th) (:func:`tradeoff` rows)."""
    plt = _pyplot()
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


def _fmt(v, digits=3):
    """A table cell: "–" for None / NaN, floats to ``digits`` places."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _sweeps_cell(m: dict) -> str:
    return f"{_fmt(m.get('sweeps_median'), 1)} ({m.get('sweeps_min')}-{m.get('sweeps_max')})"


TRACE_DESIGN_TEXT = {
    "calibrated": "the calibrated depths 2, 4, 6, 8 mm",
    "uniform": "depths drawn uniformly in [2, 8] mm",
}


def _trace_overall(designs: dict) -> list[str]:
    rows = ["| design | policy | detection | false pos. | depth RMSE mm | worst mm | "
            "50 % cov. | 90 % cov. | x / y / (x, y) RMSE mm | localised | sweeps med (min-max) |",
            "|" + " --- |" * 11]
    for design, by_rule in designs.items():
        for rule, summ in by_rule.items():
            v = summ["overall"]
            rows.append(
                f"| {design} | {rule} | {_fmt(v.get('detection_rate'))} | "
                f"{_fmt(v.get('false_positive_rate'))} | {_fmt(v.get('depth_rmse_mm'))} | "
                f"{_fmt(v.get('depth_max_abs_error_mm'))} | {_fmt(v.get('coverage_50'))} | "
                f"{_fmt(v.get('coverage_90'))} | {_xy_cell(v)} | "
                f"{_fmt(v.get('localised_rate'))} | {_sweeps_cell(v)} |")
    return rows


def _xy_cell(v: dict) -> str:
    """x / y / (x, y) RMSE (the (x, y) one alone in results without the parts)."""
    if "x_rmse_mm" not in v:
        return _fmt(v.get("xy_rmse_mm"))
    return " / ".join(_fmt(v.get(k)) for k in ("x_rmse_mm", "y_rmse_mm", "xy_rmse_mm"))


def _trace_bins(design: str, by_rule: dict) -> list[str]:
    rows = ["", f"Per 1 mm depth bin, {TRACE_DESIGN_TEXT.get(design, design)} ({design}):", "",
            "| depth bin | policy | episodes | detection | depth RMSE mm | worst mm | "
            "50 % cov. | 90 % cov. |", "|" + " --- |" * 8]
    for rule, summ in by_rule.items():
        for b in summ.get("bins", []):
            if b["episodes"]:
                rows.append(
                    f"| {b['case']} | {rule} | {b['episodes']} | "
                    f"{_fmt(b.get('detection_rate'))} | {_fmt(b.get('depth_rmse_mm'))} | "
                    f"{_fmt(b.get('depth_max_abs_error_mm'))} | {_fmt(b.get('coverage_50'))} | "
                    f"{_fmt(b.get('coverage_90'))} |")
    return rows


def _trace_reliability(design: str, by_rule: dict) -> list[str]:
    rows = ["", f"Reliability of the final P(N), {design} (all episodes; empty bins left out):",
            "", "| P(N) bin | policy | episodes | mean P(N) | nodule rate |", "|" + " --- |" * 5]
    for rule, summ in by_rule.items():
        for r in summ.get("reliability", []):
            if r["episodes"]:
                rows.append(f"| [{r['p_lo']:.1f}, {r['p_hi']:.1f}{']' if r['p_hi'] >= 1 else ')'}"
                            f" | {rule} | {r['episodes']} | {_fmt(r['p_nodule_mean'])} | "
                            f"{_fmt(r['nodule_rate'])} |")
    return rows


def trace_markdown(trace: dict) -> str:
    """The trace-level tables of ``results["trace"]``: overall per (design, policy), the
    per-bin depth metrics and the P(N) reliability table per design (older results with
    only "summaries": the calibrated design, overall)."""
    designs = trace.get("designs") or {"calibrated": trace["summaries"]}
    lines = [f"{trace['episodes_per_case']} episodes per case (the uniform design: as many "
             "nodule episodes as the calibrated one), each on an uneven surface of its own, "
             "mixture likelihoods; depth RMSE, worst error and the coverage of the central "
             "50 % / 90 % credible intervals of the final P(d) (read as a continuous "
             "density between the grid depths, jaxpalp.grid) are over the detected "
             "episodes. A policy named '<rule>+site' marginalises the site effect of the "
             "longitudinal sweeps (jaxpalp.site); '+site+width' adds the model's peak-"
             "width term (jaxpalp.width), '+site+width+x' its longitudinal x offset and "
             "lateral tactile x bias curve (models.position); the others treat every sweep's "
             "likelihood as independent (the paper's). Every lateral y is the tactile fit's "
             "(jaxpalp.signal.SignalParams.lateral_y).", ""]
    zero = trace.get("longitudinal_zero_along_mm", 0.0)
    if zero:
        lines[-1:-1] = [f"Longitudinal sweeps detect their zero indentation {zero:g} mm along "
                        "the sweep (over the nodule estimate), with the model and site effect "
                        "calibrated so.", ""]
    lines += _trace_overall(designs)
    for design, by_rule in designs.items():
        if any("bins" in s for s in by_rule.values()):
            lines += _trace_bins(design, by_rule) + _trace_reliability(design, by_rule)
    return "\n".join(lines)


def _overall_section(results: dict) -> list[str]:
    lines = [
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
            f"{_fmt(o.get('depth_max_abs_error_mm'))} | {_sweeps_cell(o)} | "
            f"{_fmt(o.get('final_max_p_depth_median'))} |"
        )
    return lines


def _case_sections(results: dict) -> list[str]:
    lines = []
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
                f"{_sweeps_cell(c)} | {_fmt(c.get('final_max_p_depth_median'))} |"
            )
    return lines


def _tradeoff_section(rows: list[dict]) -> list[str]:
    lines = ["", "## Threshold trade-off (mixture / eig)", "",
             "| P_d^th | IG^th | depth RMSE mm | sweeps median | detection |",
             "| --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['p_depth']} | {r['info_gain']} | {_fmt(r['depth_rmse_mm'])} | "
                     f"{_fmt(r['sweeps_median'], 1)} | {_fmt(r['detection_rate'])} |")
    return lines + ["", "![trade-off](tradeoff.png)"]


def _detection_text(meta: dict) -> str:
    """The lateral rule and the ambiguity waiver every controller ran (none: the paper's)."""
    if "lateral_rule" not in meta:
        return ""
    rule = {"fixed": "K_detect (the paper's)", "info": "the stiffness of most information "
            "about the nodule's presence"}.get(meta["lateral_rule"], meta["lateral_rule"])
    n = int(meta.get("ambiguous_sweeps", 0))
    return (f"Lateral sweeps at {rule}; the information-gain stop waived for up to {n} "
            f"sweep{'' if n == 1 else 's'} while P(N) is ambiguous. ")


def markdown_report(results: dict) -> str:
    """The evaluation report's markdown from the results (with their "figures" names)."""
    meta = results["meta"]
    lines = [
        "# jaxpalp evaluation: Algorithm 1 in simulation",
        "",
        f"Date {meta['date']}; machine: {meta['machine']}.",
        ("Trace level only: every episode on an uneven surface of its own, drawn from its "
         "key." if meta.get("trace_only") else
         f"Episodes per case: {meta['episodes_per_case']} (prominence level: resampled "
         f"held-out simulated campaign, seed {meta['test_seed']}; likelihoods fitted on the "
         f"training campaign, seed {meta['train_seed']}).")
        + f" Thresholds P_N^th, P_d^th, IG^th = {tuple(meta['thresholds'])}. "
        + _detection_text(meta) + f"Model: {meta['model']}.",
        "",
        "Depth RMSE and worst error are over the detected episodes. The paper (experimental "
        "likelihoods): 100 % detection, depth RMSE 0.27 mm (max 0.53), median 5 sweeps (3-10).",
        "",
    ]
    if meta.get("trace_only"):
        lines += ["Trace level only (`--trace-only`): no prominence level, no threshold sweep."]
    else:
        lines += _overall_section(results) + _case_sections(results)
    if results.get("skipped"):
        lines += ["", f"Not run: {', '.join(results['skipped'])} (the KDE route has one "
                  "component per calibration sample, which makes the I(F; d) quadrature grid "
                  "about 25 times the mixture's)."]
    if results.get("trace"):
        lines += ["", "## Trace level (raw simulated sweeps through the signal pipeline)", "",
                  "Two designs: nodules at the calibrated depths (the paper's cases) and at "
                  "depths drawn uniformly in [2, 8] mm, between the calibrated ones. The "
                  "prominence level stays at the calibrated depths: it resamples a campaign, "
                  "which exists only there.", ""]
        lines.append(results["trace"].get("markdown") or trace_markdown(results["trace"]))
    if results.get("tradeoff"):
        lines += _tradeoff_section(results["tradeoff"])
    if results.get("figures"):
        lines += ["", "## Representative palpations (Fig. 14 style)", ""]
        for name in results["figures"]:
            lines.append(f"![{name}]({name})")
    return "\n".join(lines) + "\n"
