"""Episodes per second at large batch on one accelerator (prepared for an H100-class GPU).

README's batched example with the shipped fitted model (``models.default_tables``):
``jax.jit(jax.vmap(episode))`` over B episodes, a nodule 4 mm deep, best of a few warm
calls (the first call, compile included, printed apart); beside it the lane-refilled
runner on the same episodes (``jaxpalp.table_episodes``, :mod:`jaxpalp.batch`: a fixed
number of lanes, each refilled as its episode stops), at each lane count given. Target:
>= 10^6 episodes per second with the min-variance rule on one H100. Runs anywhere: on a
CPU give a small batch (the default there is 4,096, on ``jaxpalp.batch.DEFAULT_LANES``
lanes).

Usage::

    python benchmarks/gpu_episodes.py                     # batch 2**20 on a GPU
    python benchmarks/gpu_episodes.py --batch 4096 --rules min_variance,eig --out gpu.json
    python benchmarks/gpu_episodes.py --runners lanes --lanes 65536,262144
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

RUNNERS = ("vmap", "lanes")


def _int_list(text: str, name: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"{name}: expected comma-separated ints, got {text!r}") from None
    if any(v < 1 for v in values):
        raise SystemExit(f"{name}: expected ints >= 1, got {text!r}")
    return values


def main(argv=None) -> int:
    import jax
    from common import machine
    from scaling import episode_rate, readme_episodes

    from jaxpalp import table_episodes
    from jaxpalp.batch import DEFAULT_LANES

    on_gpu = jax.default_backend() == "gpu"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2**20 if on_gpu else 4096)
    ap.add_argument("--rules", default="min_variance")
    ap.add_argument("--runners", default=",".join(RUNNERS),
                    help=f"comma-separated, of {RUNNERS}")
    ap.add_argument("--lanes", default="65536,262144" if on_gpu else str(DEFAULT_LANES),
                    help="lane counts of the lanes runner (comma-separated)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the figures (JSON)")
    args = ap.parse_args(argv)
    if args.batch < 1:
        raise SystemExit(f"--batch: expected an int >= 1, got {args.batch}")
    runners = args.runners.split(",")
    if not set(runners) <= set(RUNNERS):
        raise SystemExit(f"--runners: expected some of {RUNNERS}, got {args.runners!r}")
    lane_counts = _int_list(args.lanes, "--lanes")
    rows = []
    for rule in args.rules.split(","):
        ctrl, batched, cell = readme_episodes(rule)
        fns = {}
        if "vmap" in runners:
            fns["vmap"] = batched
        if "lanes" in runners:
            for lanes in lane_counts:
                fns[f"lanes {lanes}"] = (lambda k, c, lanes=lanes, ctrl=ctrl: table_episodes(
                    ctrl, ctrl.lateral, ctrl.longitudinal, c, k, lanes=min(lanes, args.batch)))
        for runner, fn in fns.items():
            r = {"rule": rule, "runner": runner,
                 **episode_rate(ctrl, fn, cell, args.batch, args.repeats)}
            rows.append(r)
            print(f"{rule:12s} {runner:12s} batch {r['batch']:,} on {r['device']}: "
                  f"{r['episodes_per_s']:,.0f} episodes / s (warm {r['warm_s']:.3f} s, first "
                  f"call {r['first_call_s']:.1f} s, median sweeps {r['median_sweeps']:.0f})",
                  flush=True)
    doc = {"machine": machine(), "target": ">= 1e6 episodes / s (min-variance, one H100)",
           "rows": rows}
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
