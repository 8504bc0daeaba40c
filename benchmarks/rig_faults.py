"""The rig link's fault-injection figures (docs/rig.md): hostile messages to a live
``RigServer`` on loopback, and kill points around every append of the run log.

* messages: ``--messages`` seeded hostile messages (:func:`hw.faults.hostile_messages`:
  random, truncated, bit-flipped, bound-breaking, wrongly typed) sent one at a time to a
  live server, each of which must be answered by exactly one reply; then a well-formed
  session (hello, stiffness, zero, sweep) whose recording must equal the direct rig's.
  Reported: messages, replies by type, server faults (unexpected exceptions it survived)
  and deaths (its thread gone).
* kill points: for each session scenario (completed after three sweeps, completed after
  six, aborted at its first sweep), each append of its run log and each mode of
  :data:`hw.faults.KILL_MODES`, the session is killed there (or its disk fills), resumed
  on a fresh rig, and compared with the uninterrupted session: a sweep is *lost* when the
  resumed log lacks one of the uninterrupted log's sweeps or differs from it, *repeated*
  when it is logged twice or the rig is asked again for a sequence whose raw recording
  (a sweep record or ``pending.json``) or abort was durable before the kill.

Run: ``python benchmarks/rig_faults.py [--messages 20000] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

from common import machine

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests"))

#: (depth mm, seed, force limit N) of each scenario.
SCENARIOS = {"completed_3": (2.0, 3, 15.0), "completed_6": (6.0, 1, 15.0),
             "aborted_1": (2.0, 3, 3.0)}


def messages(n: int, seed: int = 16) -> dict:
    import zmq

    from hw.faults import hostile_messages
    from hw.rig import SweepCommand
    from hw.simrig import SimRig
    from hw.zmq import RigServer, ZmqRig
    from hw.zmq.protocol import MAX_FRAME_BYTES, decode, encode

    srv = RigServer(SimRig(2.0, seed=7, model="table"), "tcp://127.0.0.1:*",
                    heartbeat_s=0.05).start()
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(srv.endpoint)
    sock.send_multipart(encode("hello", 0, client="fuzz"))
    sock.poll(2000)
    sock.recv_multipart()
    replies, missing, doubled = {}, 0, 0
    t0 = time.perf_counter()
    for frames in hostile_messages(seed, n):
        sock.send_multipart(frames)
        if not sock.poll(2000):
            missing += 1
            continue
        h, _ = decode(sock.recv_multipart())
        replies[h["type"]] = replies.get(h["type"], 0) + 1
        while sock.poll(0):
            sock.recv_multipart()
            doubled += 1
    elapsed = time.perf_counter() - t0
    big = zmq.Context.instance().socket(zmq.DEALER)
    big.setsockopt(zmq.LINGER, 0)
    big.connect(srv.endpoint)
    big.send_multipart([b"\0" * (MAX_FRAME_BYTES + 1)])
    big.close(0)
    sock.close(0)
    cmd = SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 120.0, 30.0, 25.0)
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:
        rig.set_stiffness(0.68)
        rig.find_zero(31.9, 0.0)
        rec = rig.sweep(cmd)
    direct = SimRig(2.0, seed=7, model="table")
    direct.set_stiffness(0.68)
    ok = rec == direct.sweep(cmd)
    alive = srv._thread.is_alive()
    srv.stop()
    return {"messages": n, "seed": seed, "replies": replies, "unanswered": missing,
            "extra_replies": doubled, "server_faults": srv.faults,
            "server_deaths": int(not alive), "session_after_ok": bool(ok),
            "seconds": elapsed}


def kill_points() -> dict:
    from hw_reference import scipy_features

    from hw.faults import KILL_MODES, CountingRig, Crash, write_faults
    from hw.runlog import RunLogWarning, read_log
    from hw.runner import resume, run_session
    from hw.safety import SafetyLimits
    from hw.simrig import SimRig
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])

    def rig(s):
        depth, seed, force = SCENARIOS[s]
        return CountingRig(SimRig(depth, (20.0, 60.0), seed=seed, model="table",
                                  safety=SafetyLimits(max_force_n=force)))

    def records(log):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RunLogWarning)
            return read_log(log)[1]

    def sweeps(log):
        return [(r["sequence"], r["observation"], r["recording"]["sha256"])
                for r in records(log) if r["type"] == "sweep"]

    out = {"points": 0, "lost": 0, "repeated": 0, "wrong_result": 0, "by_scenario": {}}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        for s, (_, seed, _) in SCENARIOS.items():
            with write_faults(None) as count:
                ref = run_session(rig(s), ctrl, base / f"ref_{s}", seed=seed,
                                  process=scipy_features, progress=False)
            ref_sweeps = sweeps(base / f"ref_{s}")
            n = 0
            for mode in KILL_MODES:
                for at in range(count.appends):
                    log = base / f"{s}_{mode}_{at}"
                    try:
                        with write_faults(at, mode):
                            run_session(rig(s), ctrl, log, seed=seed, process=scipy_features,
                                        progress=False)
                    except (Crash, OSError):
                        pass
                    pending = log / "pending.json"
                    durable = {r["sequence"] for r in records(log)
                               if r["type"] in ("sweep", "abort")}
                    if pending.exists():
                        durable.add(json.loads(pending.read_text())["sequence"])
                    again = rig(s)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", RunLogWarning)
                        res = resume(log, again, ctrl, process=scipy_features, progress=False)
                    got = sweeps(log)
                    seqs = [g[0] for g in got]
                    out["points"] += 1
                    n += 1
                    out["lost"] += sum(r not in got for r in ref_sweeps)
                    out["repeated"] += (len(seqs) - len(set(seqs))) + len(
                        durable & set(again.swept))
                    out["wrong_result"] += (res.status, res.result) != (ref.status,
                                                                        ref.result)
            out["by_scenario"][s] = {"appends": count.appends, "points": n,
                                     "sweeps": len(ref_sweeps), "status": ref.status}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=20000)
    p.add_argument("--json", default=None, metavar="OUT")
    args = p.parse_args()
    res = {"machine": machine(), "messages": messages(args.messages),
           "kill_points": kill_points()}
    m, k = res["messages"], res["kill_points"]
    print(f"# rig faults, {res['machine']}")
    print(f"{m['messages']} hostile messages in {m['seconds']:.1f} s: replies {m['replies']}, "
          f"{m['unanswered']} unanswered, {m['extra_replies']} extra; server faults "
          f"{m['server_faults']}, deaths {m['server_deaths']}; well-formed session after: "
          f"{'ok' if m['session_after_ok'] else 'FAILED'}")
    print(f"{k['points']} kill points ({k['by_scenario']}): {k['lost']} lost, "
          f"{k['repeated']} repeated sweeps, {k['wrong_result']} wrong results")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
