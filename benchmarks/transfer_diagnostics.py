"""What the covariate transfer lacks where n = 25 misses the full refit.

Two measurements on the campaigns and the covariate model of
``eval_transfer.py --covariate`` (the same cache, sizes, keys and few-shot draws), per
target and fold (fit on campaign f, palpate campaign 1 - f, every model on the fold's
episode key), depth RMSE in closed loop:

- **ceiling**: ``few_shot_transfer`` conditioned on the *whole* training campaign (the
  refit's data) against the refit. Near the refit: the seven tissue parameters can follow
  the target and the n = 25 shortfall is data; well above it: the shared shape moved by
  them cannot, however many sweeps it gets.
- **site**: the n = 25 few-shot draws taken from the training campaign (what
  ``run_covariate`` does: other nodules and surface than the palpated ones) against the
  same draws taken from the palpated campaign itself, beside the zero-shot model. Every
  trial of one condition of a campaign sits over one nodule and patch of surface; if
  the sweeps of the palpated campaign do much better, the transfer is taking the few
  sweeps' own site biases for tissue effects.

Writes benchmarks/results/transfer_diagnostics.md (and .json).

    .venv/bin/python benchmarks/transfer_diagnostics.py --cache DIR \\
        --targets stiffer30 thick30 nodule10 stiffer60 speed40
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer_cache  # noqa: E402  (the evaluation's cache, sizes and keys)
import transfer_config as cfg  # noqa: E402
from transfer_covariate import covariate_setup  # noqa: E402
from transfer_runs import fold_setup  # noqa: E402
from transfer_tables import write_results  # noqa: E402


def run(targets, *, cache, seed: int = 0, repeats: int | None = None, log=print) -> dict:
    import jax

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import few_shot, few_shot_transfer, zero_shot
    from jaxpalp.io import machine_description
    from models.covariate import CovariateSpanWarning

    setup = covariate_setup(False, cache=cache, seed=seed, log=log, repeats=repeats,
                                targets=tuple(targets), method="svi", library=None)
    size, cm = setup.size, setup.cm
    names = (*cfg.TARGETS, *cfg.OUTSIDE, *cfg.WEAK)
    n = 25
    rows = []
    t0 = time.perf_counter()
    for name in size["targets"]:
        idx = names.index(name)
        camps = [transfer_cache.simulate(name, 2000 + idx + 100 * f, size, setup.cache)
                 for f in range(2)]
        c = transfer_cache.target_covariates(name)
        far = name in cfg.OUTSIDE
        res = {k: [] for k in ("refit", "ceiling", "zero_shot", "n25_other", "n25_same")}
        for f in range(2):
            # run_covariate's fold: the same campaigns and episode key
            train, test, _, evaluate = fold_setup(camps, f, seed + 17 * idx, size, setup.timed)

            def ev(model, evaluate=evaluate):
                return evaluate(model)["rmse_mm"]

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CovariateSpanWarning)
                res["refit"].append(ev(fit_svi(from_campaign(train), seed=seed)))
                res["ceiling"].append(ev(few_shot_transfer(cm, c, from_campaign(train),
                                                           seed=seed, extrapolate=far)))
                res["zero_shot"].append(ev(zero_shot(cm, c, n_nodes=size["nodes"],
                                                     seed=seed, extrapolate=far)))
                for r in range(size["n_repeats"]):
                    kk = jax.random.fold_in(jax.random.PRNGKey(seed + 1000 * f + 17 * idx),
                                            1000 * n + r)  # run_covariate's draw keys
                    for src, label in ((train, "n25_other"), (test, "n25_same")):
                        cal = few_shot(src, n, kk, lateral_share=size["lateral_share"])
                        res[label].append(ev(few_shot_transfer(cm, c, cal, seed=seed + r,
                                                               extrapolate=far)))
        row = {"target": name, "description": (cfg.TARGETS | cfg.OUTSIDE | cfg.WEAK)[name][2],
               "rmse_mm": {k: float(np.mean(v)) for k, v in res.items()},
               "runs_mm": res}
        rows.append(row)
        m = row["rmse_mm"]
        log(f"{name}: refit {m['refit']:.3f}, ceiling {m['ceiling']:.3f}, zero-shot "
            f"{m['zero_shot']:.3f}, n25 other campaign {m['n25_other']:.3f}, n25 same "
            f"campaign {m['n25_same']:.3f} mm")
    out = {"sizes": {k: list(v) if isinstance(v, tuple) else v for k, v in size.items()},
           "machine": machine_description(),
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "rows": rows, "total_s": time.perf_counter() - t0}
    return write_results("transfer_diagnostics", out, markdown(out), log)


def markdown(out: dict) -> str:
    s = out["sizes"]
    lines = [
        "What the covariate transfer lacks (benchmarks/transfer_diagnostics.py, "
        f"{out['date']}). Depth RMSE (mm), closed loop ({s['n_episodes']} episodes per "
        "condition), means over 2 folds (fit on one campaign of the target, palpate the "
        f"other; {s['n_trials']} trials per cell), the covariate model of "
        f"eval_transfer.py --covariate ({s['library']} library phantoms). Ceiling: the "
        "transfer conditioned on the whole training campaign. n = 25: "
        f"{s['n_repeats']} draws per fold with run_covariate's keys, from the training "
        "campaign (other nodules) or from the palpated campaign itself (its own nodules).",
        "",
        "| target | full refit | ceiling (all training rows) | ceiling / refit | zero-shot "
        "| n = 25, other campaign | n = 25, palpated campaign |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        m = r["rmse_mm"]
        lines.append(f"| {r['description']} | {m['refit']:.3f} | {m['ceiling']:.3f} | "
                     f"{m['ceiling'] / m['refit']:.2f} | {m['zero_shot']:.3f} | "
                     f"{m['n25_other']:.3f} | {m['n25_same']:.3f} |")
    lines += ["", f"Wall time {out['total_s']:.0f} s on {out['machine']}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=None, help="eval_transfer's campaign cache folder")
    ap.add_argument("--targets", nargs="+", default=["stiffer30", "thick30", "nodule10",
                                                     "stiffer60", "speed40"],
                    choices=(*cfg.TARGETS, *cfg.OUTSIDE, *cfg.WEAK))
    ap.add_argument("--repeats", type=int, default=None, help="few-shot draws per fold")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    run(a.targets, cache=a.cache, seed=a.seed, repeats=a.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
