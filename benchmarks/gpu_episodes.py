"""Episodes per second at large batch on one accelerator (prepared for an H100-class GPU).

README's batched example with the shipped fitted model (``models.default_tables``):
``jax.jit(jax.vmap(episode))`` over B episodes, a nodule 4 mm deep, best of a few warm
calls (the first call, compile included, printed apart). Target: >= 10^6 episodes per
second with the min-variance rule on one H100. Runs anywhere: on a CPU give a small
batch (the default there is 4,096).

Usage::

    python benchmarks/gpu_episodes.py                     # batch 2**20 on a GPU
    python benchmarks/gpu_episodes.py --batch 4096 --rules min_variance,eig --out gpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    import jax
    from common import machine
    from scaling import episode_rate, readme_episodes

    on_gpu = jax.default_backend() == "gpu"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2**20 if on_gpu else 4096)
    ap.add_argument("--rules", default="min_variance")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the figures (JSON)")
    args = ap.parse_args(argv)
    if args.batch < 1:
        raise SystemExit(f"--batch: expected an int >= 1, got {args.batch}")
    rows = []
    for rule in args.rules.split(","):
        ctrl, batched, cell = readme_episodes(rule)
        r = {"rule": rule, **episode_rate(ctrl, batched, cell, args.batch, args.repeats)}
        rows.append(r)
        print(f"{rule:12s} batch {r['batch']:,} on {r['device']}: {r['episodes_per_s']:,.0f} "
              f"episodes / s (warm {r['warm_s']:.3f} s, first call {r['first_call_s']:.1f} s, "
              f"median sweeps {r['median_sweeps']:.0f})", flush=True)
    doc = {"machine": machine(), "target": ">= 1e6 episodes / s (min-variance, one H100)",
           "rows": rows}
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
