"""The run log's record store: the hand-written CRC-32 journal (``hw.runlog``) against
SQLite (the standard library's ``sqlite3``, WAL), for append latency and crash behaviour.

Both stores get the same records (shaped like a session's sweep / belief records, about
1 KB of JSON each) and make each append durable before it returns: the journal writes one line
and fsyncs; SQLite commits one transaction in WAL mode with ``synchronous=FULL`` (the
setting that survives a power loss; ``NORMAL`` is measured too, durable only against a
process kill). Latency: median and 99th percentile of one append, and of the two-record
append that ends an aborted session (abort + result: one ``write`` for the journal, one
transaction for SQLite). Crash behaviour: a child process appends records as fast as it
can and reports each durable append on a pipe; it is SIGKILLed after a seeded random
delay; the store is then reopened and every acknowledged record must be there, intact
(journal: :func:`hw.runlog.read_log`, a torn last line discarded; SQLite: ``PRAGMA
integrity_check``). A kill does not drop the page cache, so this measures what a killed
process leaves, not a power loss.

Run: ``python benchmarks/runlog_store.py [--appends 300] [--kills 20] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from common import machine

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))


def _records(n: int) -> list[dict]:
    """``n`` records shaped like a session's (sweep and belief in turn)."""
    base = {
        "sweep": {"type": "sweep", "sequence": 0, "time_unix_s": 1.7e9,
                  "command": {"sequence": 0, "direction": "lateral",
                              "stiffness_nm_per_rad": 0.68, "start_mm": [31.9, 0.0],
                              "length_mm": 120.0, "speed_mm_per_s": 30.0,
                              "indentation_mm": 25.0},
                  "zero_mm": 0.0, "action": {"direction": 0, "stiffness_index": 3},
                  "recording": {"file": "sweeps/sweep_0000.nc", "sha256": "0" * 64},
                  "features": {"prominence": 0.4123, "t_peak": 6.1, "x_n": 21.3, "y_n": 60.2,
                               "valid": True},
                  "observation": {"prominence_n": 0.4123, "x_mm": 21.3, "y_mm": 60.2}},
        "belief": {"type": "belief", "sequence": 0, "p_nodule": 0.93, "max_p_depth": 0.31,
                   "info_gain_nats": 0.8, "valid": True,
                   "p_depth": [1.0 / 32] * 32, "compute_s": 0.004,
                   "next_action": {"direction": 1, "stiffness_index": 7}, "continue": True},
    }
    kinds = ("sweep", "belief")
    return [{**base[kinds[i % 2]], "sequence": i // 2} for i in range(n)]


class Journal:
    name = "journal (CRC-32 lines, fsync)"

    def __init__(self, d: Path):
        from hw.runlog import RunLog

        self.log = RunLog.create(d, {"bench": True})

    def append(self, records: list[dict]) -> None:
        self.log.append_all(records)

    def close(self) -> None:
        self.log.close()

    @staticmethod
    def count(d: Path) -> tuple[int, str]:
        from hw.runlog import read_log

        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            _, records, _ = read_log(d)
        return len(records), "torn last line discarded" if w else "clean"


class Sqlite:
    def __init__(self, d: Path, synchronous: str = "FULL"):
        d.mkdir(parents=True, exist_ok=True)
        self.name = f"sqlite3 WAL synchronous={synchronous}"
        self.db = sqlite3.connect(d / "records.db", isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute(f"PRAGMA synchronous={synchronous}")
        self.db.execute("CREATE TABLE IF NOT EXISTS records (seq INTEGER PRIMARY KEY, "
                        "type TEXT NOT NULL, body TEXT NOT NULL)")

    def append(self, records: list[dict]) -> None:
        self.db.execute("BEGIN IMMEDIATE")
        self.db.executemany("INSERT INTO records (type, body) VALUES (?, ?)",
                            [(r["type"], json.dumps(r, sort_keys=True, separators=(",", ":")))
                             for r in records])
        self.db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()

    @staticmethod
    def count(d: Path) -> tuple[int, str]:
        db = sqlite3.connect(d / "records.db")
        try:
            ok = db.execute("PRAGMA integrity_check").fetchone()[0]
            return db.execute("SELECT COUNT(*) FROM records").fetchone()[0], ok
        finally:
            db.close()


STORES = {"journal": Journal, "sqlite_full": lambda d: Sqlite(d, "FULL"),
          "sqlite_normal": lambda d: Sqlite(d, "NORMAL")}


def latency(store, records: list[dict], batch: int) -> dict:
    times = []
    for i in range(0, len(records) - batch + 1, batch):
        t0 = time.perf_counter()
        store.append(records[i:i + batch])
        times.append(time.perf_counter() - t0)
    times.sort()
    return {"median_ms": 1e3 * statistics.median(times),
            "p99_ms": 1e3 * times[min(len(times) - 1, int(0.99 * len(times)))],
            "appends": len(times)}


def child(kind: str, d: str) -> None:
    """Append for ever, printing the count of durable appends (killed by the parent)."""
    store = STORES[kind](Path(d))
    records = _records(3000)
    out = sys.stdout
    for i in range(10**9):
        store.append([records[i % len(records)]])
        out.write(f"{i + 1}\n")
        out.flush()


def kills(kind: str, n: int, seed: int, base: Path) -> dict:
    rng = random.Random(seed)
    lost = torn = bad = 0
    acked_total = 0
    for k in range(n):
        d = base / f"{kind}_{k}"
        proc = subprocess.Popen([sys.executable, __file__, "--child", kind, str(d)],
                                stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ, PYTHONPATH=str(ROOT)))
        first = proc.stdout.readline()  # started and appending
        assert first.strip() == "1", first
        time.sleep(rng.uniform(0.05, 0.4))
        proc.send_signal(signal.SIGKILL)
        rest = proc.communicate()[0].split()
        acked = int(rest[-1]) if rest else 1
        acked_total += acked
        count, state = (Journal.count(d) if kind == "journal" else Sqlite.count(d))
        lost += max(0, acked - count)
        torn += state == "torn last line discarded"
        bad += state not in ("ok", "clean", "torn last line discarded")
    return {"kills": n, "acknowledged_appends": acked_total, "lost_acknowledged": lost,
            "torn_tails_discarded": torn, "integrity_failures": bad}


def run(appends: int = 300, n_kills: int = 20, seed: int = 0) -> dict:
    records = _records(appends)
    out = {"machine": machine(), "appends": appends, "stores": {}}
    with tempfile.TemporaryDirectory(dir=os.environ.get("RUNLOG_BENCH_DIR")) as tmp:
        base = Path(tmp)
        out["filesystem_dir"] = "RUNLOG_BENCH_DIR" if os.environ.get("RUNLOG_BENCH_DIR") \
            else "the default temporary directory"
        for kind, make in STORES.items():
            row = {}
            for batch in (1, 2):
                store = make(base / f"lat_{kind}_{batch}")
                try:
                    row[f"append_{batch}"] = latency(store, records, batch)
                finally:
                    store.close()
            row["kill"] = kills(kind, n_kills, seed, base)
            out["stores"][kind] = row
    return out


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3])
        return
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--appends", type=int, default=300)
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, metavar="OUT")
    args = p.parse_args()
    res = run(args.appends, args.kills, args.seed)
    print(f"# run-log stores, {res['appends']} appends, {res['machine']}")
    print(f"{'store':34s} {'1 rec med/p99 ms':>18s} {'2 rec med/p99 ms':>18s}  kills: "
          "acked / lost / torn / integrity failures")
    for kind, r in res["stores"].items():
        a, b, k = r["append_1"], r["append_2"], r["kill"]
        name = Journal.name if kind == "journal" else f"sqlite3 WAL {kind.split('_')[1].upper()}"
        print(f"{name:34s} {a['median_ms']:8.3f} / {a['p99_ms']:7.3f} "
              f"{b['median_ms']:8.3f} / {b['p99_ms']:7.3f}  {k['kills']} kills: "
              f"{k['acknowledged_appends']} / {k['lost_acknowledged']} / "
              f"{k['torn_tails_discarded']} / {k['integrity_failures']}")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
