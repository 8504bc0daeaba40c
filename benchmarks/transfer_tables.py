"""The transfer evaluation's tables: one Markdown and one JSON file per experiment under
benchmarks/results/ (few-shot transfer, covariate model, active few-shot plan)."""

from __future__ import annotations

import json

import numpy as np
from transfer_config import RESULTS, SOURCES


def write_results(stem: str, out: dict, md: str, log=print) -> dict:
    """``results/STEM.md`` and ``results/STEM.json``; the table to ``log``; ``out``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.md").write_text(md)
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1))
    log(md)
    return out


def format_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: source {ev['source']['rmse_mm']:.2f}"]
    cells += [f"n{n} {ev[f'n{n}']['rmse_mm']:.2f}" for n in shots]
    cells.append(f"refit {ev['refit']['rmse_mm']:.2f} mm")
    if "n25" in ev:
        cells.append(f"n25/refit {ev['n25']['ratio_to_refit']:.2f}")
    return ", ".join(cells)


def _population_text(out: dict) -> str:
    pop = out.get("population") or {}
    if pop.get("kind", "default") == "default":
        return "Population prior of the tissue parameters: the hand-set default."
    names = [SOURCES[n][2] for n in pop["sources"]]
    how = ("the joint hierarchical fit, SVI" if pop["kind"] == "learnt" else
           "per-tissue transfers summarised by moments")
    return (f"Population prior of the tissue parameters: learnt (learn_population, "
            f"{how}) from "
            f"the source phantom and {len(names)} other source phantoms ("
            f"{', '.join(names)}; one campaign each, none a target's value), the same "
            f"for every target{_tails(pop)}.")


def _shape_text(out: dict) -> str:
    if out.get("shape", "source") == "source":
        return "Shared shape of the transfer: the source model's. "
    return ("Shared shape of the transfer: a model fitted on the pooled source phantoms "
            "(the population's library; its closed loop as it is: 'pooled library'). ")


def _tails(pop: dict) -> str:
    dfs = {v.get("df") for v in pop.get("by_direction", {}).values()}
    if dfs in (set(), {None}):
        return ""
    return ", with Student-t tails (df " + ", ".join(f"{v:g}" for v in sorted(dfs)) + ")"


def to_markdown(out: dict) -> str:
    shots = out["sizes"]["shots"]
    s = out["sizes"]
    lib = any("library" in r["results"] for r in out["rows"])
    head = (["target", "source"] + (["pooled library"] if lib else [])
            + [f"n = {n}" for n in shots] + ["full refit", "n=25 / refit [90 %]"])
    lines = [
        f"Depth RMSE (mm) / detection rate / false-positive rate, closed loop "
        f"({s['n_episodes']} episodes per condition: nodule at 2, 4, 6, 8 mm and none). "
        f"Each target is simulated twice (two keys: other surface, other nodule sites; "
        f"{s['n_trials']} trials per cell each); fold f fits on campaign f and palpates "
        f"the other, every model of a fold on the same episode key; the figures are means "
        f"over the 2 folds (transferred: and over {s['n_repeats']} few-shot draws per "
        f"fold, +- the sd over draws). Source model: fitted on a {s['source_trials']}-"
        f"trial campaign of the source phantom. Few-shot sweeps: "
        f"{100 * s['lateral_share']:.0f} % lateral, conditions cycling, stiffness levels "
        f"stratified; SVI with the full-covariance guide; predictive tables of "
        f"{s['n_draws']} posterior draws for every model. {_population_text(out)} "
        f"{_shape_text(out)}"
        f"Interval: bootstrap over the "
        f"draws. Prominences by "
        f"{out['features']}; simulator {out.get('simulator', '?')}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        sd = r.get("rmse_sd_over_draws_mm")
        spread = f" +- {sd:.2f}" if sd is not None and np.isfinite(sd) else ""
        return (f"{r['rmse_mm']:.2f}{spread} / {100 * r['detection_rate']:.0f} % / "
                f"{100 * r['false_positive_rate']:.0f} %")

    for row in out["rows"]:
        ev = row["results"]
        if "n25" in ev:
            r = ev["n25"]
            lo, hi = r["ratio_interval_90"]
            verdict = "met" if r["ratio_to_refit"] <= 1.2 else "missed"
            ratio = f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}] ({verdict})"
        else:
            ratio = "-"
        refit = cell(ev["refit"]) + " (folds " + ", ".join(
            f"{v:.2f}" for v in ev["refit"]["rmse_folds_mm"]) + ")"
        lines.append("| " + " | ".join(
            [row["description"], cell(ev["source"])]
            + ([cell(ev["library"])] if lib else []) + [cell(ev[f"n{n}"]) for n in shots]
            + [refit, ratio]) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


def format_active_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: refit {ev['refit']['rmse_mm']:.3f} mm"]
    for n in shots:
        for kind in ("strat_n", "act_n", "rob_n"):
            r = ev.get(f"{kind}{n}")
            if r is not None:
                cells.append(f"{kind}{n} {r['rmse_mm']:.3f} ({r['ratio_to_refit']:.2f}x)")
    return ", ".join(cells)


def active_markdown(out: dict) -> str:
    s = out["sizes"]
    shots = s["shots"]
    floor = out.get("tau_floor")
    kinds = {"strat_n": "stratified", "act_n": "active"} | (
        {"rob_n": f"robust active (tau floor {floor:g} s)"} if floor else {})
    head = ["target", "full refit"]
    for n in shots:
        for label in kinds.values():
            head += [f"n = {n} {label}", f"n = {n} {label} / refit [90 %]"]
        head += [f"I(F; node) n = {n}: {' / '.join(kinds.values())} (nats, lat. + long.)",
                 f"active plan n = {n} (lat. / long.)"]
    lines = [
        "The active few-shot plan (fitting.transfer.active_plan: greedy on the "
        "expected information about the latent tissue effect, from the covariates alone) "
        "against the stratified draws (few_shot), both transferred with the covariate "
        "model's prior (few_shot_transfer). Depth RMSE (mm) / detection / false positives, "
        f"closed loop ({s['n_episodes']} episodes per condition), means over 2 folds (two "
        f"campaigns per target, {s['n_trials']} trials per cell; fit on one, palpate the "
        f"other, every model of a fold on the same episode key), {s['n_repeats']} draws "
        "per fold (the stratified draws are run_covariate's; the active plan is one design "
        "per target, its trials drawn at random per draw). Covariate model: "
        + ("a given file" if out.get("model") == "file" else
           f"fitted on {s['library']} library phantoms and the source phantom")
        + (". Robust active: planned as if every tissue parameter's latent sd were at "
           "least the given fraction of its unit s (models.hierarchical."
           "DEFAULT_POPULATION_SCALE), the transfer's prior unchanged" if floor else "")
        + ". I(F; node): the "
        "expected information of the design about the zero-shot model's latent-effect node "
        "(under the model's own spread; 64 nodes per direction: at most log 64 = 4.16 "
        f"nats each), plan_information. Prominences by {out['features']}; simulator "
        f"{out['simulator']}.",
        "",
        f"Run: {out['run']['finished_utc']} on {out['run']['cpus']} CPUs (load "
        + ", ".join(f"{v:.1f}" for v in out["run"]["load_1_5_15"])
        + f" at the end; 1, 5, 15 min), `{out['run']['command']}`; sizes: "
        f"{'reduced' if out['reduced'] else 'full'} COV_SIZES (targets' campaigns "
        f"{s['n_trials']} trials at every {s['stiffness_stride']}. level), shots "
        f"{', '.join(map(str, shots))}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        return _rmse_cell(r, 3)

    for row in out["rows"]:
        ev = row["results"]
        cells = [row["description"], cell(ev["refit"]) + " (folds " + ", ".join(
            f"{v:.3f}" for v in ev["refit"]["rmse_folds_mm"]) + ")"]
        for n in shots:
            for kind in kinds:
                r = ev[f"{kind}{n}"]
                lo, hi = r["ratio_interval_90"]
                cells += [cell(r), f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}]"]
            cells.append(" / ".join(" + ".join(f"{v:.2f}" for v in ev[f"{k}{n}"][
                "information_nats"].values()) for k in kinds))
            cells.append(" / ".join(" / ".join(str(v) for v in row["plans"][f"{lab}{n}"][
                "counts"].values()) for lab in ("", "robust") if f"{lab}{n}" in row["plans"]))
        lines.append("| " + " | ".join(cells) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


def format_covariate_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: zero-shot {ev['zero_shot']['rmse_mm']:.2f}"]
    cells += [f"cov n{n} {ev[f'cov_n{n}']['rmse_mm']:.2f}" for n in shots]
    cells += [f"plain n{n} {ev[f'plain_n{n}']['rmse_mm']:.2f}" for n in shots]
    cells.append(f"refit {ev['refit']['rmse_mm']:.2f} mm")
    cells.append(f"zero/refit {ev['zero_shot']['ratio_to_refit']:.2f}")
    return ", ".join(cells)

_PHI_NAMES = ("offset", "log_gain", "stiffness_slope", "log_noise", "nn_offset",
              "nn_stiffness_slope", "nn_log_noise")


def _lacking(row: dict) -> str:
    """The tissue parameter the covariates mispredict most (largest few-shot shift from
    the zero-shot prior, in prior sds), per direction."""
    parts = []
    for d, z in row.get("phi_shift_in_prior_sd", {}).items():
        j = int(np.argmax(np.abs(z)))
        parts.append(f"{d[:3]}. {_PHI_NAMES[j]} {z[j]:+.1f} sd")
    return "; ".join(parts) or "-"


def _rmse_cell(r: dict, digits: int) -> str:
    """'RMSE +- sd over the draws / detection / false positives' of one model's results."""
    sd = None
    if "rmse_draws_mm" in r and np.size(r["rmse_draws_mm"]) > 1:
        sd = float(np.std(np.concatenate(r["rmse_draws_mm"]), ddof=1))
    spread = f" +- {sd:.{digits}f}" if sd is not None else ""
    return (f"{r['rmse_mm']:.{digits}f}{spread} / {100 * r['detection_rate']:.0f} % / "
            f"{100 * r['false_positive_rate']:.0f} %")


def covariate_markdown(out: dict) -> str:
    s = out["sizes"]
    shots = s["shots"]
    lib = out["library"]
    head = (["target", "zero-shot", "zero / refit"]
            + [f"n = {n} with covariates" for n in shots]
            + [f"n = {n} / refit [90 %]" for n in shots]
            + [f"n = {n} without covariates" for n in shots]
            + ["pooled library, no covariates", "full refit", "largest few-shot shift"])
    lines = [
        f"The covariate-conditioned likelihood (degree {s.get('degree', 2)} per "
        f"covariate). Depth RMSE (mm) / detection rate / "
        f"false-positive rate, closed loop ({s['n_episodes']} episodes per condition: "
        f"nodule at 2, 4, 6, 8 mm and none), means over 2 folds (two campaigns per target, "
        f"{s['n_trials']} trials per cell; fit on one, palpate the other, every model of a "
        f"fold on the same episode key). Covariate model: fitted by "
        f"{out.get('method', 'svi').upper()} on a library of {s['library']} simulated "
        f"phantoms and the source phantom ({s.get('source_trials', '?')} trials per "
        f"cell; the paper's 25 mm, 16 mm nodules, 30 mm/s) (Latin hypercube over modulus, "
        f"thickness, nodule diameter, speed, "
        f"indentation, and the unknown friction and surface roughness; "
        f"{s['library_trials']} trials per cell at every {s['library_stride']}"
        f"{'nd' if s['library_stride'] == 2 else 'rd'} stiffness level), on the shape of a "
        f"model fitted on the library's pooled rows. Zero-shot: the target's covariates "
        f"alone, the latent tissue effect integrated as a mixture over {s['nodes']} "
        f"scrambled-Sobol nodes. n = {', '.join(map(str, shots))}: "
        f"{s['n_repeats']} few-shot draws per fold (+- sd over draws), with covariates "
        f"(the covariate model's population prior) and without (the same shape, the "
        f"hand-set prior). Targets: zero-shot within 1.5x of the refit's RMSE, "
        f"n = 25 within 1.1x. 'Largest few-shot shift': the tissue parameter the n = 25 "
        f"posterior moved furthest from the covariates' prediction, in prior sds (what the "
        f"covariates mispredict for that target). Library span: "
        + "; ".join(f"{d}: " + ", ".join(f"{n} [{a:g}, {b:g}]" for n, a, b in zip(
            v["names"], v["lo"], v["hi"], strict=True)) for d, v in
            list(lib["covariates"].items())[:1])
        + ". Latent effect sd (tau, mean): "
        + "; ".join(f"{d} {np.round(v, 2).tolist()}" for d, v in lib["tau_mean"].items())
        + f". Prominences by {out['features']}; simulator {out['simulator']}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        return _rmse_cell(r, 2)

    for row in out["rows"]:
        ev = row["results"]
        z = ev["zero_shot"]["ratio_to_refit"]
        desc = row["description"] + (f" (outside: {', '.join(row['outside_span'])})"
                                     if row["outside_span"] else "")
        cells = [desc, cell(ev["zero_shot"]),
                 f"{z:.2f} ({'met' if z <= 1.5 else 'missed'})"]
        cells += [cell(ev[f"cov_n{n}"]) for n in shots]
        for n in shots:
            r = ev[f"cov_n{n}"]
            lo, hi = r["ratio_interval_90"]
            cells.append(f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}] "
                         f"({'met' if r['ratio_to_refit'] <= 1.1 else 'missed'})")
        cells += [cell(ev[f"plain_n{n}"]) + f" ({ev[f'plain_n{n}']['ratio_to_refit']:.2f}x)"
                  for n in shots]
        cells += [cell(ev["library"]) + f" ({ev['library']['ratio_to_refit']:.2f}x)",
                  cell(ev["refit"]) + " (folds " + ", ".join(
                      f"{v:.2f}" for v in ev["refit"]["rmse_folds_mm"]) + ")",
                  _lacking(row)]
        lines.append("| " + " | ".join(cells) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    if out.get("note"):
        lines += ["", out["note"]]
    return "\n".join(lines) + "\n"
