#!/usr/bin/env python3
"""Per-node CPU share of a harness run (issue 15): runs `tests/harness ARGS...`, reads each node's
pid from the harness's `started <role> (pid N)` lines, and samples utime + stime from
/proc/<pid>/stat over a window once every node is up. Prints one JSON line: the mean share of
one core per role (processes of the same role averaged) over the window, and the window.

    tests/tools/cpu_share.py --start-s 5 --window-s 20 -- --task square --robots 6 --episodes 6 --mode hitl --record

With `--up` (nodes up, no goals: the idle figures) the harness gets SIGINT after the window.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STARTED = re.compile(r"started (\S+) \(pid (\d+)\)")
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime, stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--start-s", type=float, default=5.0, help="wait after the last node started")
    ap.add_argument("--window-s", type=float, default=20.0, help="sampling window")
    ap.add_argument("harness_args", nargs=argparse.REMAINDER)
    a = ap.parse_args()
    args = [x for x in a.harness_args if x != "--"]
    proc = subprocess.Popen([str(ROOT / "tests" / "harness"), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    pids: dict[int, str] = {}
    last_start = [time.monotonic()]
    final: list[str] = []

    def read_err() -> None:
        for line in proc.stderr:  # type: ignore[union-attr]
            sys.stderr.write(line)
            if m := STARTED.search(line):
                role = m.group(1).split("/")[-1]
                pids[int(m.group(2))] = role
                last_start[0] = time.monotonic()

    def read_out() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            final.append(line)

    threads = [threading.Thread(target=read_err, daemon=True), threading.Thread(target=read_out, daemon=True)]
    for t in threads:
        t.start()
    while proc.poll() is None and (not pids or time.monotonic() - last_start[0] < a.start_s):
        time.sleep(0.2)
    before = {p: cpu_s(p) for p in list(pids)}
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < a.window_s:
        time.sleep(0.2)
    window = time.monotonic() - t0
    after = {p: cpu_s(p) for p in before}
    if "--up" in args and proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    share: dict[str, list[float]] = defaultdict(list)
    for p, c0 in before.items():
        c1 = after[p]
        if c0 is not None and c1 is not None:
            share[pids[p]].append((c1 - c0) / window)
    rc = proc.wait()
    for t in threads:
        t.join(timeout=5)
    result = {
        "window_s": round(window, 2),
        "load_avg_1min": os.getloadavg()[0],
        "harness_exit": rc,
        "cpu_share_of_one_core": {r: round(sum(v) / len(v), 4) for r, v in sorted(share.items())},
        "processes": {r: len(v) for r, v in sorted(share.items())},
        "harness_final": json.loads(final[-1]) if final and final[-1].startswith("{") else None,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
