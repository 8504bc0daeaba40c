"""``make bench``: every side-by-side benchmark, its ratio against the recorded one.

Each ``bench_*.py`` module exposes ``run()`` returning result rows (see common.row):
jaxpalp's figure and its reference's, both measured in this run, in this process, and
their ratio (> 1 means jaxpalp is faster). Only those ratios can fail the run: one that
falls below half of the ratio recorded in ``recorded.json`` fails it (exit 1), so a
slower or busier machine, which slows both sides, does not. Absolute figures (times,
rates) and constants (the paper's 27 h FE time) are printed beside the table with their
targets, never asserted. The run's wall time is printed against its budget (10 min on
the recording machine), also not asserted.

``--record`` rewrites recorded.json with this run's rows (each with the run's date,
machine and ``run_load_average_1min``), the machine and the date, keeping the recorded
rows of modules this run left out; ``--only NAME[,NAME...]`` runs those modules;
``--full`` adds the slow figures that are not ratios (NUTS on the whole campaign, the
held-out fit scores: ~5 min more).
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import os
import sys
import time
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
#: ``run()`` arguments of ``make bench`` (the modules' own defaults with ``--full``).
FAST = {"bench_fit": {"nuts": False, "scores": False}}
#: The wall time ``make bench`` is meant to fit in on the recording machine (s).
BUDGET_S = 600.0


def _as_rows(module: str, r: dict) -> dict:
    """Result rows of the modules that return their own figure dicts."""
    if "name" in r:
        return r
    if module == "bench_signal":
        return row("40k-sample sweep -> prominence", r["jaxpalp_s"], r["reference_s"],
                   "scipy savgol_filter + pybaselines asls", target=">= 10x, <= 5 ms",
                   **{k: v for k, v in r.items() if not k.endswith("_s")})
    raise ValueError(f"{module}: run() returned no 'name': {sorted(r)}")


def _fmt(v: float, unit: str) -> str:
    if unit == "s":
        return f"{v * 1e3:.3f} ms" if v < 1 else f"{v:.2f} s"
    return f"{v:,.0f} {unit}"


def _absolute(rows: list[dict]) -> list[str]:
    """The absolute figures and constants of the rows (printed, never asserted)."""
    lines = []
    for r in rows:
        lines.append(f"- {r['name']}: jaxpalp {_fmt(r['jaxpalp'], r['unit'])}, reference "
                     f"{_fmt(r['reference'], r['unit'])}" + (f" (target {r['target']})"
                                                            if r.get("target") else ""))
        if "vmap_episodes_per_s" in r:  # bench_episodes: the two runners side by side
            lines.append(f"  - lanes over README's vmapped example: {r['lanes_over_vmap']:.2f}x "
                         f"wall, {r['lanes_over_vmap_cpu']:.2f}x CPU time ("
                         f"{r['lanes']} lanes; same final states: {r['same_states_as_vmap']})")
        if "shared_program_s" in r:  # bench_decision: own program, shared one, floor
            lines.append(f"  - shared program (the controller's leaves passed per call) "
                         f"{_fmt(r['shared_program_s'], 's')}: the own program "
                         f"{r['shared_over_own']:.2f}x faster; identity jit of the step's "
                         f"arguments {_fmt(r['dispatch_floor_s'], 's')}; same results: "
                         f"{r['same_as_shared']}")
        for k, what in r.get("constants", {}).items():
            v = r.get(k)
            lines.append(f"  - {k}: {v:.6g} ({what})" if isinstance(v, float)
                         else f"  - {k}: {v} ({what})")
    return lines


def main(argv=None) -> int:
    from common import machine

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--record", action="store_true", help="write recorded.json")
    ap.add_argument("--only", help="run one benchmark module")
    ap.add_argument("--full", action="store_true",
                    help="the modules' own defaults (NUTS and the fit scores too)")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    wall = {}
    recorded_path = HERE / "recorded.json"
    recorded = json.loads(recorded_path.read_text()) if recorded_path.exists() else {}
    rows, errors = [], []
    only = None if args.only is None else set(args.only.split(","))
    if only is not None and not only <= set(MODULES):
        print(f"--only: expected some of {', '.join(MODULES)}, got {args.only!r}")
        return 2
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for name in MODULES:
        if only is not None and name not in only:
            continue
        if not (HERE / f"{name}.py").exists():
            print(f"[skip] {name}: not present")
            continue
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(name)
            out = mod.run(**({} if args.full else FAST.get(name, {})))
            rows.extend(_as_rows(name, r) for r in (out if isinstance(out, list) else [out]))
        except Exception as e:  # report, and go on with the other benchmarks
            print(f"[error] {name}: {type(e).__name__}: {e}")
            errors.append(name)
        wall[name] = time.perf_counter() - t0
        print(f"[done] {name}: {wall[name]:.0f} s", flush=True)
    failed = []
    total = time.perf_counter() - t_start
    print(f"\nmachine: {machine()}, load average at the start {load:.1f}\n")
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
    print("\nabsolute figures and constants (printed, not asserted: they follow the machine):")
    print("\n".join(_absolute(rows)))
    print(f"\nwall time: {total:.0f} s (budget {BUDGET_S:.0f} s on the recording machine; "
          "not asserted): " + ", ".join(f"{k} {v:.0f} s" for k, v in wall.items()))
    if args.record:
        today = datetime.date.today().isoformat()
        kept_wall = {k: v for k, v in recorded.get("wall_s", {}).items()
                     if k not in wall and k != "total"}
        doc = {
            "machine": machine(),
            "date": today,
            # the modules' wall times, this run's and the kept ones'; total: their sum
            "wall_s": {**kept_wall, **wall,
                       "total": sum(kept_wall.values()) + sum(wall.values())},
            "rows": {r["name"]: {**r, "date": today, "machine": machine(),
                                 "run_load_average_1min": load} for r in rows} | {
                k: {"date": recorded.get("date"), "machine": recorded.get("machine"), **v}
                for k, v in recorded.get("rows", {}).items()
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
