"""``make bench``: every side-by-side benchmark, its ratio against the recorded one.

Each ``bench_*.py`` module exposes ``run()`` returning result rows (see common.row):
jaxpalp's figure, the reference's, their ratio (> 1 means jaxpalp is faster). The ratios
recorded on the reference machine live in ``recorded.json``; a ratio that falls below
half of its recorded value fails the run (exit 1). ``--record`` rewrites recorded.json
with this run's figures, the machine and the date; ``--only NAME`` runs one module.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import row  # noqa: E402

MODULES = (
    "bench_decision",
    "bench_episodes",
    "bench_signal",
    "bench_campaign",
    "bench_fit",
    "bench_rig_latency",
)


def _as_rows(module: str, r: dict) -> dict:
    """Result rows of the modules that return their own figure dicts."""
    if "name" in r:
        return r
    if module == "bench_signal":
        return row("40k-sample sweep -> prominence", r["jaxpalp_s"], r["reference_s"],
                   "scipy savgol_filter + pybaselines asls", target=">= 10x, <= 5 ms",
                   **{k: v for k, v in r.items() if not k.endswith("_s")})
    if module == "bench_campaign":
        return row(f"campaign, {r['n_sweeps']} sweeps with features",
                   r["campaign_warm_with_features_s"], r["paper_fe_reference_s"],
                   "the paper's 2D FE, 27 h on 16 cores (not run)", target="<= 60 s",
                   simulate_warm_s=r["simulate_warm_s"], simulate_cold_s=r["simulate_cold_s"])
    raise ValueError(f"{module}: run() returned no 'name': {sorted(r)}")


def _fmt(v: float, unit: str) -> str:
    if unit == "s":
        return f"{v * 1e3:.3f} ms" if v < 1 else f"{v:.2f} s"
    return f"{v:,.0f} {unit}"


def main(argv=None) -> int:
    from common import machine

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--record", action="store_true", help="write recorded.json")
    ap.add_argument("--only", help="run one benchmark module")
    args = ap.parse_args(argv)
    recorded_path = HERE / "recorded.json"
    recorded = json.loads(recorded_path.read_text()) if recorded_path.exists() else {}
    rows, errors = [], []
    for name in MODULES:
        if args.only and name != args.only:
            continue
        if not (HERE / f"{name}.py").exists():
            print(f"[skip] {name}: not present")
            continue
        try:
            mod = importlib.import_module(name)
            out = mod.run()
            rows.extend(_as_rows(name, r) for r in (out if isinstance(out, list) else [out]))
        except Exception as e:  # report, and go on with the other benchmarks
            print(f"[error] {name}: {type(e).__name__}: {e}")
            errors.append(name)
    failed = []
    print(f"\nmachine: {machine()}\n")
    print("| benchmark | jaxpalp | reference | ratio | recorded | target |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        rec = recorded.get("rows", {}).get(r["name"], {}).get("ratio")
        ok = rec is None or r["ratio"] >= 0.5 * rec
        if not ok:
            failed.append(r["name"])
        print(f"| {r['name']} | {_fmt(r['jaxpalp'], r['unit'])} | "
              f"{_fmt(r['reference'], r['unit'])} ({r['reference_impl']}) | "
              f"{r['ratio']:.1f}x | {'' if rec is None else f'{rec:.1f}x'}"
              f"{'' if ok else ' FELL BELOW HALF'} | {r.get('target', '')} |")
    if args.record:
        doc = {
            "machine": machine(),
            "date": datetime.date.today().isoformat(),
            "rows": {r["name"]: r for r in rows} | {
                k: v for k, v in recorded.get("rows", {}).items()
                if k not in {r["name"] for r in rows}
            },
        }
        recorded_path.write_text(json.dumps(doc, indent=1, default=float) + "\n")
        print(f"\nrecorded to {recorded_path.name}")
    if failed:
        print(f"\nFAILED: ratio below half of the recorded one: {', '.join(failed)}")
    if errors:
        print(f"\nFAILED: benchmarks that raised: {', '.join(errors)}")
    return 1 if failed or errors else 0


if __name__ == "__main__":
    sys.exit(main())
